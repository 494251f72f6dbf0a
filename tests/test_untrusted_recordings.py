"""Recordings are untrusted input (issue 12, item 5).

Each hostile file is built here: a zstd zip bomb, malformed ``hil.CanFrame``
payloads, huge length fields, metadata naming a scenario outside the checkout
or with another SHA-256, bad candump lines. ``hil dump`` and ``hil replay``
must answer each with exit code 2 and one line naming where the problem is,
never a traceback, and must not inflate the bomb.
"""

from __future__ import annotations

import hashlib
import json
import struct
import tracemalloc
from pathlib import Path

import pytest
import zstandard

import hil.recording.dump  # noqa: F401 - imported before tracemalloc counts
import hil.recording.replay  # noqa: F401
from hil.cli import main
from hil.recording.frames import frame_payload
from hil.recording.mcap_reader import (
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
)
from hil.recording.schemas import CAN_FRAME_SCHEMA, CAN_SCHEMA_NAME, METADATA_NAME
from hil.scenario import load_scenario, run_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "tentacle.toml"
GOOD = frame_payload("virtual:cell", "rx", 0x080, b"")
BOMB_BYTES = 512 << 20


# --- MCAP records, serialised by hand so each can be made hostile --------------------------
def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _map(d: dict[str, str]) -> bytes:
    body = b"".join(_s(k) + _s(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _schema_record(schema_id: int, name: str, data: bytes) -> bytes:
    return _record(
        OP_SCHEMA,
        struct.pack("<H", schema_id)
        + _s(name)
        + _s("jsonschema")
        + struct.pack("<I", len(data))
        + data,
    )


def _channel_record(channel_id: int, schema_id: int, topic: str, metadata: dict) -> bytes:
    return _record(
        OP_CHANNEL,
        struct.pack("<HH", channel_id, schema_id) + _s(topic) + _s("json") + _map(metadata),
    )


def message(payload: bytes, seq: int = 0, channel: int = 1) -> bytes:
    return _record(OP_MESSAGE, struct.pack("<HIQQ", channel, seq, 0, 0) + payload)


def chunk(
    records: bytes,
    *,
    compressed: bytes | None = None,
    compression: str = "",
    usize: int | None = None,
    name_length: int | None = None,
) -> bytes:
    data = records if compressed is None else compressed
    name = compression.encode()
    body = (
        struct.pack("<QQQI", 0, 0, len(records) if usize is None else usize, 0)
        + struct.pack("<I", len(name) if name_length is None else name_length)
        + name
        + struct.pack("<Q", len(data))
        + data
    )
    return _record(OP_CHUNK, body)


def mcap_file(path: Path, *chunks: bytes, metadata: dict | None = None) -> tuple[Path, int]:
    """An MCAP file: header, schema, channel, metadata, the given records, data end, footer
    without summary. Returns the path and the byte offset of the first given record."""
    meta = {"time_mode": "stepped", "cell": "tentacle", **(metadata or {})}
    head = (
        MAGIC
        + _record(OP_HEADER, _s("") + _s("test"))
        + _schema_record(1, CAN_SCHEMA_NAME, json.dumps(CAN_FRAME_SCHEMA).encode())
        + _channel_record(1, 1, "/can/virtual:cell", {})
        + _record(OP_METADATA, _s(METADATA_NAME) + _map(meta))
    )
    tail = (
        _record(OP_DATA_END, struct.pack("<I", 0))
        + struct.pack("<BQQQI", OP_FOOTER, 20, 0, 0, 0)
        + MAGIC
    )
    path.write_bytes(head + b"".join(chunks) + tail)
    return path, len(head)


def run(capsys, *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    err = capsys.readouterr().err.strip()
    return code, err


def assert_one_line_error(code: int, err: str, *words: str) -> None:
    assert code == 2, err
    assert err.startswith("hil: error: ") and "\n" not in err and "Traceback" not in err, err
    for word in words:
        assert word in err, err


COMMANDS = [
    ("dump",),
    ("replay", "--scenario", str(SCENARIO)),
    ("replay", "--scenario", str(SCENARIO), "--against", "host"),
]


# --- the zip bomb ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bomb() -> bytes:
    """512 MiB of zeros as one zstd frame (~16 KiB), compressed piecewise."""
    cobj = zstandard.ZstdCompressor(level=1).compressobj()
    zeros = bytes(1 << 20)
    parts = [cobj.compress(zeros) for _ in range(BOMB_BYTES >> 20)]
    parts.append(cobj.flush())
    data = b"".join(parts)
    assert len(data) < 64 << 10
    return data


@pytest.mark.parametrize(
    "declared, words",
    [
        (
            BOMB_BYTES,
            ["declares 536870912 uncompressed bytes, past the limit of 64 MiB", "--max-chunk-mib"],
        ),
        (1024, ["inflates past the 1024 uncompressed bytes it declares"]),
    ],
    ids=["honest size", "lying size"],
)
@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_zstd_bomb_is_refused_without_inflating_it(
    tmp_path, capsys, bomb, declared, words, command
):
    path, at = mcap_file(
        tmp_path / "bomb.mcap", chunk(b"", compressed=bomb, compression="zstd", usize=declared)
    )
    run(capsys, command[0], str(path), *command[1:])  # imports (scipy, ...) are not the reading
    tracemalloc.start()
    try:
        code, err = run(capsys, command[0], str(path), *command[1:])
        _now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert_one_line_error(code, err, f"{path}: Chunk record at byte {at}: ", *words)
    assert peak < 32 << 20, f"peak {peak / 2**20:.1f} MiB while refusing the bomb"


def test_raised_chunk_limit_still_refuses_a_chunk_that_inflates_past_its_declared_size(
    tmp_path, capsys, bomb
):
    """The limit bounds what a chunk may declare; inflation never goes past the declaration."""
    path, at = mcap_file(
        tmp_path / "bomb.mcap", chunk(b"", compressed=bomb, compression="zstd", usize=4 << 20)
    )
    code, err = run(capsys, "dump", str(path), "--max-chunk-mib", "2")
    assert_one_line_error(code, err, "past the limit of 2 MiB")
    code, err = run(capsys, "dump", str(path), "--max-chunk-mib", "8")
    assert_one_line_error(
        code,
        err,
        f"Chunk record at byte {at}: inflates past the 4194304 uncompressed bytes it declares",
    )


def test_lz4_bomb_is_refused_after_its_declared_size(tmp_path, capsys):
    lz4_frame = pytest.importorskip("lz4.frame")
    c = lz4_frame.LZ4FrameCompressor()
    bomb = c.begin() + b"".join(c.compress(bytes(1 << 20)) for _ in range(64)) + c.flush()
    path, at = mcap_file(
        tmp_path / "lz4.mcap", chunk(b"", compressed=bomb, compression="lz4", usize=1000)
    )
    assert_one_line_error(
        *run(capsys, "dump", str(path)),
        f"Chunk record at byte {at}: inflates past the 1000 uncompressed bytes it declares",
    )


def test_corrupt_zstd_data_is_named(tmp_path, capsys):
    path, at = mcap_file(
        tmp_path / "z.mcap",
        chunk(message(GOOD), compressed=b"\x28\xb5\x2f\xfd garbage", compression="zstd"),
    )
    assert_one_line_error(
        *run(capsys, "dump", str(path)), f"Chunk record at byte {at}: corrupt zstd data"
    )


def test_chunk_limit_flag_rejects_nonsense(tmp_path, capsys):
    path, _ = mcap_file(tmp_path / "ok.mcap", chunk(message(GOOD)))
    assert_one_line_error(
        *run(capsys, "dump", str(path), "--max-chunk-mib", "0"), "--max-chunk-mib", "> 0"
    )


def test_zstd_chunk_of_our_writer_reads_back(tmp_path, capsys):
    """The same path with honest data: what the limits must not refuse."""
    records = b"".join(message(GOOD, k) for k in range(1000))
    compressed = zstandard.ZstdCompressor().compress(records)
    path, _ = mcap_file(
        tmp_path / "ok.mcap", chunk(records, compressed=compressed, compression="zstd")
    )
    assert main(["dump", str(path)]) == 0
    assert "# 1000 frames" in capsys.readouterr().out


# --- malformed payloads and lengths ---------------------------------------------------------
def frame_json(**changes) -> bytes:
    obj = json.loads(GOOD) | changes
    return json.dumps({k: v for k, v in obj.items() if v is not ...}).encode()


BAD_PAYLOADS = {
    "not JSON": (b"\x89PNG not json", "is not JSON"),
    "JSON list": (b"[1, 2, 3]", "is a JSON list, not an object"),
    "deep nesting": (b"[" * 100_000, "is not JSON"),
    "missing data": (frame_json(data=...), "lacks 'data'"),
    "bad base64": (frame_json(data="!!!!"), "'data': not base64"),
    "unpadded base64": (frame_json(data="AAE"), "'data': not base64"),
    "id as string": (frame_json(id="0x80"), "'id': expected an integer"),
    "id as bool": (frame_json(id=True), "'id': expected an integer"),
    "flag as int": (frame_json(remote=1), "'remote': expected true or false"),
    "data as list": (frame_json(data=[1, 2]), "'data': expected a string"),
    "11-bit id too large": (frame_json(id=0x800), "'id': expected 0..0x7FF"),
    "unknown direction": (frame_json(direction="up"), "'direction': expected"),
    "unknown key": (frame_json(colour="red"), "unknown key 'colour'"),
    "9 bytes classic": (frame_json(data="AAECAwQFBgcI", dlc=9), "9 bytes, more than a classic"),
    "dlc mismatch": (frame_json(data="AAE=", dlc=5), "'dlc' 5 does not match its 2 data bytes"),
    "brs without fd": (frame_json(brs=True), "'brs' is set on a classic frame"),
}


@pytest.mark.parametrize("name", BAD_PAYLOADS)
@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_malformed_frame_payload_names_its_record(tmp_path, capsys, name, command):
    payload, words = BAD_PAYLOADS[name]
    other = message(b"{}", channel=9)  # a channel of no CAN schema: not read as a frame
    path, at = mcap_file(tmp_path / "bad.mcap", chunk(other + message(payload)))
    code, err = run(capsys, command[0], str(path), *command[1:])
    assert_one_line_error(
        code,
        err,
        f"{path}: Message record at byte {len(other)} of "
        f"the chunk at byte {at} (uncompressed): hil.CanFrame "
        f"payload",
        words,
    )


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_huge_compression_name_length(tmp_path, capsys, command):
    path, at = mcap_file(tmp_path / "name.mcap", chunk(message(GOOD), name_length=0xFFFFFFFF))
    code, err = run(capsys, command[0], str(path), *command[1:])
    assert_one_line_error(
        code,
        err,
        f"Chunk record at byte {at}: the compression name "
        "(4294967295 bytes at byte 32 of the body) runs past the "
        "end of the record",
    )


def test_unknown_compression_is_named(tmp_path, capsys):
    path, at = mcap_file(tmp_path / "brotli.mcap", chunk(message(GOOD), compression="brotli"))
    assert_one_line_error(
        *run(capsys, "dump", str(path)),
        f"Chunk record at byte {at}",
        "unsupported chunk compression 'brotli'; accepted: zstd, lz4, none",
    )


def test_huge_top_level_record_length_is_refused_unread(tmp_path, capsys):
    record = struct.pack("<BQ", OP_CHANNEL, 1 << 40) + bytes(64)
    path, at = mcap_file(tmp_path / "long.mcap", record)
    # the file is far shorter than the record: the length is refused, not read
    assert_one_line_error(
        *run(capsys, "dump", str(path)),
        f"Channel record at byte {at}: {1 << 40} bytes long, past the limit of 16 MiB",
        "--max-record-mib",
    )


def test_record_longer_than_its_chunk(tmp_path, capsys):
    records = message(GOOD) + struct.pack("<BQ", OP_MESSAGE, 10_000) + bytes(30)
    path, at = mcap_file(tmp_path / "cut.mcap", chunk(records))
    assert_one_line_error(
        *run(capsys, "dump", str(path)),
        f"Message record at byte {len(message(GOOD))} of the chunk at byte "
        f"{at} (uncompressed): 10000 bytes long, runs past the end of its chunk",
    )


def test_message_shorter_than_its_header(tmp_path, capsys):
    path, at = mcap_file(tmp_path / "short.mcap", chunk(_record(OP_MESSAGE, b"\x01\x00\x00")))
    assert_one_line_error(
        *run(capsys, "dump", str(path)),
        f"Message record at byte 0 of the chunk at byte {at} (uncompressed)",
        "sequence",
        "runs past the end of the record (3 bytes)",
    )


def test_summary_start_outside_the_file(tmp_path, capsys):
    path, _ = mcap_file(tmp_path / "s.mcap", chunk(message(GOOD)))
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, len(data) - 37 + 9, len(data) * 10)
    path.write_bytes(bytes(data))
    assert_one_line_error(
        *run(capsys, "dump", str(path)),
        "Footer record at byte",
        "summary start",
        "outside the file",
    )


# --- metadata -------------------------------------------------------------------------------
def test_metadata_device_kind_must_be_one_we_ship(tmp_path, capsys):
    path, _ = mcap_file(
        tmp_path / "kind.mcap",
        chunk(message(GOOD)),
        metadata={"nodes": json.dumps({"4": "../../../etc/passwd"})},
    )
    assert_one_line_error(
        *run(capsys, "dump", str(path)), "Metadata record at byte", "key 'nodes'", "stepper_card"
    )


def test_metadata_seed_must_be_an_integer(tmp_path, capsys):
    path, _ = mcap_file(tmp_path / "seed.mcap", chunk(message(GOOD)), metadata={"seed": "1e9x"})
    assert_one_line_error(
        *run(capsys, "replay", str(path), "--scenario", str(SCENARIO)),
        "key 'seed': expected an integer",
    )


@pytest.fixture
def no_scenario_load(monkeypatch):
    """Fails the test if replay loads a scenario file."""
    import hil.scenario

    def refuse(path, *args, **kwargs):
        raise AssertionError(f"replay opened {path}")

    monkeypatch.setattr(hil.scenario, "load_scenario", refuse)


@pytest.mark.parametrize(
    "recorded", ["{outside}", "../../../../../../../{outside}", "scenarios/../../{outside_name}"]
)
def test_metadata_scenario_outside_the_checkout_is_not_opened(
    tmp_path, capsys, recorded, no_scenario_load
):
    outside = tmp_path / "evil.toml"
    outside.write_bytes(SCENARIO.read_bytes())  # even with the right SHA-256
    recorded = recorded.format(
        outside=str(outside).lstrip("/") if recorded[0] == "." else outside,
        outside_name=outside.name,
    )
    path, _ = mcap_file(
        tmp_path / "meta.mcap",
        chunk(message(GOOD)),
        metadata={
            "scenario": recorded,
            "source_sha256": hashlib.sha256(outside.read_bytes()).hexdigest(),
        },
    )
    assert_one_line_error(
        *run(capsys, "replay", str(path)), "outside the checkout", "pass --scenario FILE"
    )


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "short.mcap"
    run_scenario(load_scenario(SCENARIO), duration_s=0.05, record=path)
    return path


def test_metadata_scenario_with_another_sha256_is_refused(tmp_path, capsys, short_recording):
    assert main(["replay", str(short_recording)]) == 0  # the recorded hash: replays
    digest = hashlib.sha256(SCENARIO.read_bytes()).hexdigest().encode()
    data = short_recording.read_bytes()
    assert data.count(digest) == 1
    tampered = tmp_path / "tampered.mcap"
    tampered.write_bytes(data.replace(digest, b"0" * 64))
    capsys.readouterr()
    assert_one_line_error(
        *run(capsys, "replay", str(tampered)),
        "scenarios/tentacle.toml",
        "is not the file the recording was made from",
        "pass --scenario FILE",
    )
    assert main(["replay", str(tampered), "--scenario", str(SCENARIO)]) == 0


# --- python-can logs ------------------------------------------------------------------------
BAD_LINES = {
    "too many fields": ("(0.100000) vcan0 080# junk", "too many values to unpack"),
    "not hex": ("(0.100000) vcan0 0G0#00", "invalid literal"),
    "9 bytes classic": (
        "(0.100000) vcan0 181#000102030405060708",
        "9 data bytes in a classic frame",
    ),
    "11-bit id too large": ("(0.100000) vcan0 FFF#00", "CAN ID 0xFFF out of range"),
    "nan time": ("(nan) vcan0 080#", "time stamp nan"),
}


@pytest.mark.parametrize("name", BAD_LINES)
@pytest.mark.parametrize("command", COMMANDS[:2], ids=" ".join)
def test_bad_candump_line_names_file_and_line(tmp_path, capsys, name, command):
    line, words = BAD_LINES[name]
    log = tmp_path / "bad.log"
    log.write_text(f"(0.000000) vcan0 704#00\n\n{line}\n(0.2) vcan0 080#\n")
    assert_one_line_error(
        *run(capsys, command[0], str(log), *command[1:]),
        f"{log}: line 3: cannot read as candump log: ",
        words,
    )


def test_blf_object_size_past_the_limit_names_its_byte(tmp_path, capsys):
    import can

    log = tmp_path / "run.blf"
    with can.BLFWriter(str(log)) as writer:
        writer.on_message_received(can.Message(arbitration_id=0x80, data=b"", timestamp=1.0))
    data = bytearray(log.read_bytes())
    header_size = struct.unpack_from("<I", data, 4)[0]
    assert data[header_size : header_size + 4] == b"LOBJ"
    struct.pack_into("<I", data, header_size + 8, 0xFFFFFFF0)  # the object's size
    log.write_bytes(bytes(data))
    assert_one_line_error(
        *run(capsys, "dump", str(log)),
        f"{log}: byte {header_size + 16}: cannot read as Vector BLF: an object of",
        "--max-record-mib",
    )


def test_blf_container_bomb_is_refused(tmp_path, capsys):
    """A zlib log container of 512 MiB of zeros (~0.5 MiB): refused after the chunk limit."""
    import zlib

    cobj = zlib.compressobj(9)
    inflated = b"".join([cobj.compress(bytes(1 << 20)) for _ in range(512)] + [cobj.flush()])
    header = bytearray(144)
    header[0:4], header[4:8] = b"LOGG", struct.pack("<I", 144)
    body = struct.pack("<H6xL4x", 2, 512 << 20) + inflated
    obj = struct.pack("<4sHHLL", b"LOBJ", 16, 1, 16 + len(body), 10) + body
    log = tmp_path / "bomb.blf"
    log.write_bytes(bytes(header) + obj + bytes(-len(obj) % 4))
    tracemalloc.start()
    try:
        code, err = run(capsys, "dump", str(log), "--max-chunk-mib", "4")
        _now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert_one_line_error(
        code,
        err,
        f"{log}: byte 144: cannot read as Vector BLF: a log container inflating past 4194304 bytes",
    )
    assert peak < 32 << 20, f"peak {peak / 2**20:.1f} MiB while refusing the bomb"
