"""The JR3 bridge's DBC file: up to date, loadable by cantools, true to the virtual device.

(a) the checked-in file is what ``hil.protocols.jr3_can`` generates
(``python -m hil.protocols.jr3_can`` regenerates it);
(b) cantools loads it: one message per op code at node 0x20, the nodes, the
signals' layout and scaling;
(c) decoding what the virtual device sends gives the expected physical
values, and what cantools encodes the device understands.
"""

from __future__ import annotations

import struct

import cantools
import numpy as np
import pytest

from devices.jr3.bridge import Jr3Bridge
from hil.protocols import jr3_can as jr3
from tests.helpers import make_cell

NODE = 0x20
EXPECTED = {  # frame id -> (name, length, sender)
    0x080: ("sync", 0, "HOST"),
    0x1A0: ("start_sync", 2, "HOST"),
    0x220: ("start_async", 6, "HOST"),
    0x2A0: ("stop", 0, "HOST"),
    0x320: ("zero_offsets", 0, "HOST"),
    0x3A0: ("set_filter", 2, "HOST"),
    0x420: ("get_state", 0, "HOST"),
    0x4A0: ("get_fs_forces", 0, "HOST"),
    0x520: ("get_fs_moments", 0, "HOST"),
    0x5A0: ("reset", 0, "HOST"),
    0x120: ("acknowledge", 7, "JR3_BRIDGE"),
    0x620: ("force_data", 8, "JR3_BRIDGE"),
    0x6A0: ("moment_data", 8, "JR3_BRIDGE"),
    0x720: ("bootup", 0, "JR3_BRIDGE"),
}


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(jr3.dbc_path()))


@pytest.fixture
def cell():
    made = make_cell(
        (NODE,),
        factory=lambda n, clk: Jr3Bridge(
            n, clk, init_time_us=0, coupling=np.eye(6), noise_counts=0.0, offset_wrench=(0.0,) * 6
        ),
        host_nodes=False,
    )
    yield made
    made.close()


# --- (a) up to date ------------------------------------------------------------------------------
def test_checked_in_dbc_is_what_the_dialect_generates():
    generated = jr3.dbc_text()
    checked_in = jr3.dbc_path().read_text()
    if generated != checked_in:
        stale = [
            f"  line {n}: file {old!r} != generated {new!r}"
            for n, (old, new) in enumerate(
                zip(checked_in.splitlines(), generated.splitlines()), start=1
            )
            if old != new
        ]
        pytest.fail(
            f"{jr3.dbc_path()} is stale; run `python -m hil.protocols.jr3_can`:\n"
            + "\n".join(stale[:20])
        )


def test_generation_is_deterministic():
    assert jr3.dbc_text() == jr3.dbc_text()


# --- (b) cantools loads it ----------------------------------------------------------------------
def test_cantools_loads_one_message_per_op_code(db):
    assert {m.frame_id: (m.name, m.length, m.senders[0]) for m in db.messages} == EXPECTED
    assert sorted(n.name for n in db.nodes) == ["HOST", "JR3_BRIDGE"]
    assert all(m.comment for m in db.messages)
    assert not any(m.is_extended_frame for m in db.messages)


def test_data_signals_are_int16_scaled_by_the_default_full_scales(db):
    forces = db.get_message_by_frame_id(0x620)
    moments = db.get_message_by_frame_id(0x6A0)
    for message, names, full_scales in (
        (forces, ("Fx", "Fy", "Fz"), (200, 200, 400)),
        (moments, ("Mx", "My", "Mz"), (20, 20, 20)),
    ):
        for i, (name, fs) in enumerate(zip(names, full_scales)):
            signal = message.get_signal_by_name(name)
            assert (signal.start, signal.length, signal.is_signed) == (16 * i, 16, True)
            assert signal.byte_order == "little_endian"
            assert signal.scale == fs / 16384
            assert signal.comment
        counter = message.get_signal_by_name("frame_counter")
        assert (counter.start, counter.length, counter.is_signed) == (48, 16, False)
    assert forces.get_signal_by_name("Fz").unit == "N"
    assert moments.get_signal_by_name("Mx").unit == "N.m"


@pytest.mark.parametrize("node_id", [1, 0x20, 127])
def test_the_generator_offsets_every_id_but_sync_by_the_node_id(node_id, tmp_path):
    path = tmp_path / "jr3_bridge.dbc"
    path.write_text(jr3.dbc_text(node_id))
    ids = {m.frame_id for m in cantools.database.load_file(str(path)).messages}
    assert ids == {0x080} | {(i & 0x780) | node_id for i in EXPECTED if i != 0x080}


def test_a_one_byte_acknowledge_decodes_with_allow_truncated(db):
    ack = db.get_message_by_name("acknowledge")
    assert ack.decode(b"\x00", allow_truncated=True) == {"state": "ready"}
    assert ack.decode(b"\x01", allow_truncated=True, decode_choices=False) == {"state": 1}
    with pytest.raises(Exception):
        ack.decode(b"\x00")  # strict decoding wants all 7 bytes


# --- (c) true to the device -----------------------------------------------------------------------
def test_decoded_device_frames_give_the_applied_wrench(db, cell):
    wrench = [50.0, -25.0, 100.0, 2.5, -1.0, 0.5]
    applied = [0.0] * 6
    cell.card.wrench_source = lambda t: applied
    cell.send(0x1A0, db.encode_message("start_sync", {"cutoff": 0.0}))
    cell.sync(1)
    applied = wrench
    mark = cell.mark()
    cell.sync(1)
    decoded = {f.can_id: db.decode_message(f.can_id, f.data) for f in cell.sent(since=mark)}
    forces, moments = decoded[0x620], decoded[0x6A0]
    assert [forces[a] for a in ("Fx", "Fy", "Fz")] == pytest.approx(wrench[:3], abs=1e-9)
    assert [moments[a] for a in ("Mx", "My", "Mz")] == pytest.approx(wrench[3:], abs=0.0007)
    assert forces["frame_counter"] == moments["frame_counter"] == 1


def test_decoded_acknowledges_and_bootup(db, cell):
    assert [db.decode_message(f.can_id, f.data) for f in cell.sent(0x720)] == [{}]
    mark = cell.mark()
    cell.send(0x4A0)
    cell.send(0x520)
    cell.send(0x420)
    got = [db.decode_message(f.can_id, f.data, allow_truncated=True) for f in cell.sent(since=mark)]
    assert got == [
        {"state": "ready", "full_scale_x": 200, "full_scale_y": 200, "full_scale_z": 400},
        {"state": "ready", "full_scale_x": 200, "full_scale_y": 200, "full_scale_z": 200},
        {"state": "ready"},
    ]
    fs_nm = [got[1][f"full_scale_{a}"] * jr3.MOMENT_FS_UNIT_NM for a in "xyz"]
    assert fs_nm == pytest.approx([20.0, 20.0, 20.0])


def test_cantools_encodes_the_readme_example_the_device_understands(db, cell):
    data = db.encode_message("start_async", {"cutoff": 2.0, "period": 10_000})
    assert data == bytes.fromhex("C80010270000") == jr3.encode_start_async(2.0, 10_000)
    mark = cell.mark()
    cell.send(0x220, data)
    assert db.decode_message(0x120, cell.sent(0x120, mark)[0].data, allow_truncated=True) == {
        "state": "ready"
    }
    assert cell.card.period_us == 10_000 and cell.card.cutoff_raw == 200
    assert db.encode_message("set_filter", {"cutoff": 10.25}) == struct.pack("<H", 1025)


def test_describe_file_is_the_checked_in_dbc():
    assert Jr3Bridge(NODE, None).describe_file() == jr3.dbc_path()
    assert jr3.dbc_path().parent.name == "dbc" and jr3.dbc_path().suffix == ".dbc"
