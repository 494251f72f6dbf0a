"""CiA 301 conformance of the CANopen device base (NMT, heartbeat, SDO, PDO, EMCY).

Exercised from the host side of a one-process cell exactly as a real master
would: through canopen's own SDO client (``RemoteNode``) and with raw frames
where a conformant client could never produce the request (wrong toggle bit,
short frames, unknown command specifiers). Time is stepped: one SYNC is one
1 ms cycle of device time, so every timing assertion is exact.
"""

from __future__ import annotations

import struct

import pytest
from canopen.sdo.exceptions import SdoAbortedError

from devices.canopen.objects import ObjectStore
from devices.canopen.sdo_server import SDO_TIMEOUT_US, SdoServer
from hil.protocols import cia402 as p
from hil.protocols.cia301 import NmtCommand, NmtState, SdoAbort, SdoAbortError
from hil.protocols.cia402 import State
from tests.helpers import (
    LONG_DOMAIN_INDEX,
    LONG_STRING_DEFAULT,
    LONG_STRING_INDEX,  # noqa: F401
    WRITE_ONLY_INDEX,
    abort_code,
    cell,
    cell3,
    download_segment,
    entry_of,
    expedited_download,
    initiate_segmented_download,
    small_od,
    synthetic_cell,
    upload_request,
)

NODE = 4
SDO_TX = 0x580 + NODE
EMCY = 0x080 + NODE
HEARTBEAT = 0x700 + NODE
TPDOS = TPDO_IDS = [0x180 + NODE, 0x280 + NODE, 0x380 + NODE, 0x480 + NODE]
AX0_PROFILE_VELOCITY = p.PROFILE_VELOCITY
AX0_STATUSWORD = p.STATUSWORD


def aborted(action) -> int:
    """Run a canopen client action that must end in an SDO abort; its abort code."""
    with pytest.raises(SdoAbortedError) as info:
        action()
    return info.value.code


def write(node, index: int, sub: int, value) -> None:
    entry_of(node, index, sub).raw = value


def read(node, index: int, sub: int = 0):
    return entry_of(node, index, sub).raw


def emcy_fields(data: bytes) -> tuple[int, int, bytes]:
    """EMCY frame: (error code, error register, 5 manufacturer-specific bytes)."""
    assert len(data) == 8, data.hex()
    code, register = struct.unpack_from("<HB", data)
    return code, register, data[3:]


# =========================================================================================
# SDO abort codes (CiA 301 §7.2.4.3.17), each one reachable
# =========================================================================================
def test_access_to_missing_object_aborts_0x06020000(cell):
    assert aborted(lambda: cell.node.sdo.upload(0x5FFF, 0)) == SdoAbort.OBJECT_DOES_NOT_EXIST
    assert aborted(lambda: cell.node.sdo.download(0x5FFF, 0, b"\1\0")) == (
        SdoAbort.OBJECT_DOES_NOT_EXIST
    )
    response = cell.sdo_raw(upload_request(0x5FFF, 3))
    assert abort_code(response) == SdoAbort.OBJECT_DOES_NOT_EXIST
    assert response[1:4] == bytes((0xFF, 0x5F, 3)), "the abort names the requested object"


def test_access_to_missing_subindex_aborts_0x06090011(cell):
    assert aborted(lambda: cell.node.sdo.upload(0x1018, 9)) == SdoAbort.SUBINDEX_DOES_NOT_EXIST
    assert aborted(lambda: cell.node.sdo.download(0x1017, 1, b"\1\0")) == (
        SdoAbort.SUBINDEX_DOES_NOT_EXIST
    )
    assert abort_code(cell.sdo_raw(upload_request(0x1800, 7))) == (SdoAbort.SUBINDEX_DOES_NOT_EXIST)


@pytest.mark.parametrize(
    "index, sub", [(0x1000, 0), (0x1008, 0), (0x1018, 1), (AX0_STATUSWORD, 0), (0x1003, 1)]
)
def test_write_to_read_only_object_aborts_0x06010002(cell, index, sub):
    before = cell.card.store.get(index, sub)
    assert aborted(lambda: cell.node.sdo.download(index, sub, b"\1\2")) == (
        SdoAbort.WRITE_OF_READ_ONLY
    )
    assert abort_code(cell.sdo_raw(expedited_download(index, sub, b"\1\2\3\4"))) == (
        SdoAbort.WRITE_OF_READ_ONLY
    )
    assert cell.card.store.get(index, sub) == before


def test_read_of_write_only_object_aborts_0x06010001_in_the_store():
    store = ObjectStore(small_od())
    with pytest.raises(SdoAbortError) as info:
        store.read_bytes(WRITE_ONLY_INDEX, 0)
    assert info.value.code == SdoAbort.READ_OF_WRITE_ONLY
    store.write_bytes(WRITE_ONLY_INDEX, 0, b"\x78\x56\x34\x12")  # writing it is fine
    assert store.get(WRITE_ONLY_INDEX, 0) == 0x12345678


def test_read_of_write_only_object_aborts_0x06010001_on_the_wire():
    sent: list[bytes] = []
    server = SdoServer(ObjectStore(small_od()), sent.append, lambda: 0, lambda: True)
    server.on_request(upload_request(WRITE_ONLY_INDEX, 0))
    assert [abort_code(frame) for frame in sent] == [SdoAbort.READ_OF_WRITE_ONLY]


def test_read_of_write_only_object_aborts_0x06010001_through_canopen():
    with synthetic_cell() as cell:
        assert aborted(lambda: cell.node.sdo.upload(WRITE_ONLY_INDEX, 0)) == (
            SdoAbort.READ_OF_WRITE_ONLY
        )
        cell.node.sdo.download(WRITE_ONLY_INDEX, 0, b"\1\0\0\0")
        assert cell.card.store.get(WRITE_ONLY_INDEX, 0) == 1


def test_expedited_download_longer_than_the_object_aborts_0x06070012(cell):
    # 0x1017 is UNSIGNED16; the request indicates 4 bytes
    assert abort_code(cell.sdo_raw(expedited_download(0x1017, 0, b"\x32\0\0\0"))) == (
        SdoAbort.LENGTH_TOO_HIGH
    )
    assert abort_code(cell.sdo_raw(expedited_download(0x1017, 0, b"\x32\0\0"))) == (
        SdoAbort.LENGTH_TOO_HIGH
    )
    assert aborted(lambda: cell.node.sdo.download(0x1017, 0, b"\x32\0\0\0")) == (
        SdoAbort.LENGTH_TOO_HIGH
    )
    assert cell.card.store.get(0x1017, 0) == 100


def test_expedited_download_shorter_than_the_object_aborts_0x06070013(cell):
    # 0x1006 is UNSIGNED32; 0x1017 UNSIGNED16
    assert abort_code(cell.sdo_raw(expedited_download(0x1006, 0, b"\x10\x27"))) == (
        SdoAbort.LENGTH_TOO_LOW
    )
    assert abort_code(cell.sdo_raw(expedited_download(0x1017, 0, b"\x32"))) == (
        SdoAbort.LENGTH_TOO_LOW
    )
    assert cell.card.store.get(0x1006, 0) == 1000
    assert cell.card.store.get(0x1017, 0) == 100


def test_segmented_download_declaring_a_wrong_size_aborts_0x06070012_or_0x06070013(cell):
    assert abort_code(cell.sdo_raw(initiate_segmented_download(0x1006, 0, 5))) == (
        SdoAbort.LENGTH_TOO_HIGH
    )
    assert abort_code(cell.sdo_raw(initiate_segmented_download(0x1006, 0, 3))) == (
        SdoAbort.LENGTH_TOO_LOW
    )


def test_segmented_download_whose_segments_miss_the_declared_size_aborts_0x06070010(cell):
    # a 4-byte object, size 4 declared, 3 bytes delivered in the last segment
    assert cell.sdo_raw(initiate_segmented_download(0x1006, 0, 4))[0] == 0x60
    response = cell.sdo_raw(download_segment(0, b"\x10\x27\x00", last=True))
    assert abort_code(response) == SdoAbort.LENGTH_MISMATCH
    assert response[1:4] == b"\x06\x10\x00"
    assert cell.card.store.get(0x1006, 0) == 1000


def test_segmented_download_to_a_domain_short_of_the_declared_size_aborts_0x06070010():
    with synthetic_cell() as cell:
        assert cell.sdo_raw(initiate_segmented_download(LONG_DOMAIN_INDEX, 0, 10))[0] == 0x60
        assert cell.sdo_raw(download_segment(0, b"abcdefg", last=False))[0] == 0x20
        assert abort_code(cell.sdo_raw(download_segment(1, b"h", last=True))) == (
            SdoAbort.LENGTH_MISMATCH
        )
        assert cell.card.store.get(LONG_DOMAIN_INDEX, 0) == b""


def test_segments_beyond_the_declared_size_abort_with_a_length_code():
    with synthetic_cell() as cell:
        assert cell.sdo_raw(initiate_segmented_download(LONG_DOMAIN_INDEX, 0, 5))[0] == 0x60
        code = abort_code(cell.sdo_raw(download_segment(0, b"abcdefg", last=True)))
        assert code in (SdoAbort.LENGTH_MISMATCH, SdoAbort.LENGTH_TOO_HIGH)
        assert cell.card.store.get(LONG_DOMAIN_INDEX, 0) == b""


@pytest.mark.parametrize(
    "index, sub, value, code",
    [
        (AX0_PROFILE_VELOCITY, 0, 24_000_001, SdoAbort.VALUE_TOO_HIGH),
        (AX0_PROFILE_VELOCITY, 0, 4, SdoAbort.VALUE_TOO_LOW),
        (AX0_PROFILE_VELOCITY, 0, 0, SdoAbort.VALUE_TOO_LOW),
        (p.axis_index(p.PROFILE_VELOCITY, 3), 0, 2**32 - 1, SdoAbort.VALUE_TOO_HIGH),
        (0x2000, 1, 10_001, SdoAbort.VALUE_TOO_HIGH),
        (0x2000, 1, 199, SdoAbort.VALUE_TOO_LOW),
        (0x2003, 1, 0, SdoAbort.VALUE_TOO_LOW),
        (p.TARGET_VELOCITY, 0, -24_000_001, SdoAbort.VALUE_TOO_LOW),
        (0x1600, 0, 9, SdoAbort.VALUE_TOO_HIGH),
    ],
)
def test_value_outside_the_eds_limits_aborts_0x06090031_or_0x06090032(
    cell, index, sub, value, code
):
    before = cell.card.store.get(index, sub)
    assert aborted(lambda: write(cell.node, index, sub, value)) == code
    assert cell.card.store.get(index, sub) == before


@pytest.mark.parametrize(
    "index, sub, value",
    [
        (AX0_PROFILE_VELOCITY, 0, 5),
        (AX0_PROFILE_VELOCITY, 0, 24_000_000),
        (0x2000, 1, 200),
        (0x2000, 1, 10_000),
        (p.TARGET_VELOCITY, 0, -24_000_000),
    ],
)
def test_value_on_the_eds_limits_is_accepted(cell, index, sub, value):
    write(cell.node, index, sub, value)
    assert read(cell.node, index, sub) == value == cell.card.store.get(index, sub)


@pytest.mark.parametrize(
    "index, sub, value",
    [
        (p.MODES_OF_OPERATION, 0, 2),  # velocity mode: not supported by the card
        (p.axis_index(p.MODES_OF_OPERATION, 2), 0, 4),
        (0x1003, 0, 1),  # only 0 (clear the history) may be written
        (0x1005, 0, 0x81),  # the card consumes SYNC on 0x080 only
        (p.HOMING_METHOD, 0, 1),
        (0x1800, 2, 252),  # RTR-triggered transmission types are not supported
    ],
)
def test_invalid_value_aborts_0x06090030(cell, index, sub, value):
    before = cell.card.store.get(index, sub)
    assert aborted(lambda: write(cell.node, index, sub, value)) == SdoAbort.INVALID_VALUE
    assert cell.card.store.get(index, sub) == before


@pytest.mark.parametrize(
    "request_frame",
    [
        bytes((0xE0, 0x00, 0x10, 0x00, 0, 0, 0, 0)),  # ccs 7
        bytes((0xA0, 0x00, 0x10, 0x00, 0, 0, 0, 0)),  # ccs 5: block upload (not supported)
        bytes((0x00, 1, 2, 3, 4, 5, 6, 7)),  # download segment, no transfer open
        bytes((0x60, 0, 0, 0, 0, 0, 0, 0)),  # upload segment, no transfer open
        bytes((0xC1, 0, 0, 0, 0, 0, 0, 0)),  # end block download, no transfer open
        b"",  # no command byte at all
    ],
    ids=[
        "ccs7",
        "block-upload",
        "segment-without-transfer",
        "upload-segment-without-transfer",
        "block-end-without-transfer",
        "empty",
    ],
)
def test_invalid_command_specifier_aborts_0x05040001(cell, request_frame):
    assert abort_code(cell.sdo_raw(request_frame)) == SdoAbort.INVALID_COMMAND_SPECIFIER


@pytest.mark.parametrize("dlc", range(0, 8))
def test_malformed_short_sdo_request_gets_an_abort_never_silence(cell, dlc):
    full = upload_request(0x1000, 0)
    response = cell.sdo_raw(full[:dlc])
    assert response is not None, f"DLC {dlc}: no answer"
    assert abort_code(response) is not None, f"DLC {dlc}: answered {response.hex()}"


def test_download_segment_with_unalternated_toggle_aborts_0x05030000(cell):
    assert cell.sdo_raw(initiate_segmented_download(0x1006, 0, 4))[0] == 0x60
    response = cell.sdo_raw(download_segment(1, b"\x10\x27\0\0", last=True))  # first toggle 0
    assert abort_code(response) == SdoAbort.TOGGLE_BIT_NOT_ALTERNATED
    assert response[1:4] == b"\x06\x10\x00"
    assert cell.card.store.get(0x1006, 0) == 1000


def test_upload_segment_with_unalternated_toggle_aborts_0x05030000(cell):
    initiate = cell.sdo_raw(upload_request(0x1008, 0))
    assert initiate[0] == 0x41  # segmented, size indicated
    assert cell.sdo_raw(bytes((0x60,)) + bytes(7))[0] & 0xF0 == 0x00  # toggle 0
    assert abort_code(cell.sdo_raw(bytes((0x60,)) + bytes(7))) == (
        SdoAbort.TOGGLE_BIT_NOT_ALTERNATED
    )
    # the transfer is gone: further segments are refused
    assert abort_code(cell.sdo_raw(bytes((0x70,)) + bytes(7))) == (
        SdoAbort.INVALID_COMMAND_SPECIFIER
    )


def test_segmented_download_left_open_over_1s_of_device_time_aborts_0x05040000(cell):
    assert cell.sdo_raw(initiate_segmented_download(0x1006, 0, 4))[0] == 0x60
    assert SDO_TIMEOUT_US == 1_000_000
    start = cell.mark()
    cell.sync(1000)  # exactly 1 s: not yet
    assert [f for f in cell.sent(SDO_TX, since=start)] == []
    cell.sync(100)
    aborts = cell.sent(SDO_TX, since=start)
    assert len(aborts) == 1
    assert abort_code(aborts[0].data) == SdoAbort.TIMED_OUT
    assert aborts[0].data[1:4] == b"\x06\x10\x00"
    assert 1_000_000 < aborts[0].t_us <= 1_100_000
    # the transfer is closed: its next segment is refused, the value is untouched
    assert abort_code(cell.sdo_raw(download_segment(0, b"\x10\x27\0\0", last=True))) == (
        SdoAbort.INVALID_COMMAND_SPECIFIER
    )
    assert cell.card.store.get(0x1006, 0) == 1000


def test_client_abort_closes_the_transfer_without_reply(cell):
    assert cell.sdo_raw(initiate_segmented_download(0x1006, 0, 4))[0] == 0x60
    assert (
        cell.sdo_raw(bytes((0x80, 0x06, 0x10, 0x00)) + struct.pack("<I", SdoAbort.GENERAL_ERROR))
        is None
    )
    assert abort_code(cell.sdo_raw(download_segment(0, b"\x10\x27\0\0", last=True))) == (
        SdoAbort.INVALID_COMMAND_SPECIFIER
    )


# --- PDO configuration aborts ----------------------------------------------------------------
def invalidate(node, comm_index: int) -> int:
    cob = read(node, comm_index, 1)
    write(node, comm_index, 1, cob | 0x8000_0000)
    return cob


def test_mapping_an_unmappable_object_aborts_0x06040041(cell):
    node = cell.node
    invalidate(node, 0x1800)
    write(node, 0x1A00, 0, 0)
    assert aborted(lambda: write(node, 0x1A00, 1, 0x1000_0020)) == (
        SdoAbort.OBJECT_CANNOT_BE_MAPPED
    )  # device type: not mappable
    assert aborted(lambda: write(node, 0x1A00, 1, 0x6041_0020)) == (
        SdoAbort.OBJECT_CANNOT_BE_MAPPED
    )  # statusword is 16 bits, not 32
    invalidate(node, 0x1400)
    write(node, 0x1600, 0, 0)
    assert aborted(lambda: write(node, 0x1600, 1, 0x6041_0010)) == (
        SdoAbort.OBJECT_CANNOT_BE_MAPPED
    )  # read-only object in an RPDO


def test_mapping_more_than_64_bits_aborts_0x06040042(cell):
    node = cell.node
    invalidate(node, 0x1800)
    write(node, 0x1A00, 0, 0)
    for sub, axis in ((1, 0), (2, 1), (3, 2)):
        write(node, 0x1A00, sub, (p.axis_index(p.POSITION_ACTUAL, axis) << 16) | 0x20)
    assert aborted(lambda: write(node, 0x1A00, 0, 3)) == SdoAbort.PDO_LENGTH_EXCEEDED
    assert read(node, 0x1A00, 0) == 0
    write(node, 0x1A00, 0, 2)  # 64 bits fit
    assert read(node, 0x1A00, 0) == 2


def test_mapping_change_while_the_pdo_is_valid_aborts_0x08000022(cell):
    node = cell.node
    assert aborted(lambda: write(node, 0x1A00, 0, 0)) == SdoAbort.CANNOT_STORE_DEVICE_STATE
    assert aborted(lambda: write(node, 0x1A00, 1, 0x6064_0020)) == (
        SdoAbort.CANNOT_STORE_DEVICE_STATE
    )
    cob = read(node, 0x1800, 1)
    assert aborted(lambda: write(node, 0x1800, 1, (cob & ~0x7FF) | 0x1F0)) == (
        SdoAbort.CANNOT_STORE_DEVICE_STATE
    )  # CAN-ID change while valid
    invalidate(node, 0x1800)
    assert aborted(lambda: write(node, 0x1A00, 1, 0x6064_0020)) == (
        SdoAbort.CANNOT_STORE_DEVICE_STATE
    )  # count is not 0 yet
    assert read(node, 0x1A00, 0) == 4


def test_duplicate_heartbeat_consumer_for_one_node_aborts_0x06040043(cell):
    write(cell.node, 0x1016, 1, (5 << 16) | 200)
    assert aborted(lambda: write(cell.node, 0x1016, 2, (5 << 16) | 300)) == (
        SdoAbort.PARAMETER_INCOMPATIBILITY
    )
    assert read(cell.node, 0x1016, 2) == 0
    write(cell.node, 0x1016, 2, (6 << 16) | 300)  # another node is fine
    write(cell.node, 0x1016, 1, (5 << 16) | 250)  # re-writing the same slot is fine
    write(cell.node, 0x1016, 3, (5 << 16) | 0)  # time 0: an unused entry


@pytest.mark.parametrize("word", [(0x85 << 16) | 100, (1 << 24) | (5 << 16) | 100])
def test_heartbeat_consumer_entry_with_bad_node_id_aborts_0x06090030(cell, word):
    assert aborted(lambda: write(cell.node, 0x1016, 1, word)) == SdoAbort.INVALID_VALUE
    assert read(cell.node, 0x1016, 1) == 0


# =========================================================================================
# Segmented and block transfers of long values
# =========================================================================================
def test_segmented_upload_of_a_120_byte_string_returns_it_whole():
    with synthetic_cell() as cell:
        assert cell.node.sdo[LONG_STRING_INDEX].raw == LONG_STRING_DEFAULT
        # the same on the wire: size indicated, 18 segments with alternating toggle bits
        initiate = cell.sdo_raw(upload_request(LONG_STRING_INDEX, 0))
        assert initiate[0] == 0x41 and struct.unpack_from("<I", initiate, 4)[0] == 120
        data, toggle = b"", 0
        for n in range(18):
            segment = cell.sdo_raw(bytes((0x60 | (toggle << 4),)) + bytes(7))
            assert segment[0] >> 5 == 0 and (segment[0] >> 4) & 1 == toggle
            data += segment[1 : 8 - ((segment[0] >> 1) & 7)]
            last = segment[0] & 1
            assert bool(last) == (n == 17)
            toggle ^= 1
        assert data.decode("latin-1") == LONG_STRING_DEFAULT


def test_segmented_download_of_120_bytes_stores_them():
    data = bytes((i * 37 + 11) % 256 for i in range(120))
    with synthetic_cell() as cell:
        cell.node.sdo.download(LONG_DOMAIN_INDEX, 0, data, force_segment=True)
        assert cell.card.store.get(LONG_DOMAIN_INDEX, 0) == data
        assert cell.node.sdo.upload(LONG_DOMAIN_INDEX, 0) == data
        text = "segmented " * 12
        cell.node.sdo[LONG_STRING_INDEX].raw = text
        assert cell.card.store.get(LONG_STRING_INDEX, 0) == text
        assert cell.node.sdo[LONG_STRING_INDEX].raw == text


@pytest.mark.parametrize("length", [7, 120, 127 * 7, 1000])
def test_block_download_stores_the_value(length):
    data = bytes((i * 131 + 7) % 256 for i in range(length))
    with synthetic_cell() as cell:
        with cell.node.sdo.open(
            LONG_DOMAIN_INDEX, 0, "wb", block_transfer=True, size=len(data)
        ) as stream:
            stream.write(data)
        assert cell.card.store.get(LONG_DOMAIN_INDEX, 0) == data
        assert cell.node.sdo.upload(LONG_DOMAIN_INDEX, 0) == data
        assert cell.side.dispatcher.handler_errors == []


def test_block_download_to_a_fixed_size_object_checks_its_length(cell):
    with cell.node.sdo.open(0x1006, 0, "wb", block_transfer=True, size=4) as stream:
        stream.write(struct.pack("<I", 2000))
    assert cell.card.store.get(0x1006, 0) == 2000
    with pytest.raises(SdoAbortedError) as info:
        with cell.node.sdo.open(0x1006, 0, "wb", block_transfer=True, size=6) as stream:
            stream.write(bytes(6))
    assert info.value.code in (SdoAbort.LENGTH_TOO_HIGH, SdoAbort.LENGTH_MISMATCH)
    assert cell.card.store.get(0x1006, 0) == 2000


# =========================================================================================
# PDO remapping (CiA 301 §7.5.2.36 procedure) and data flow
# =========================================================================================
def remap(node, comm_index: int, map_index: int, entries: list[int]) -> None:
    """The CiA 301 procedure: invalidate, count 0, entries, count, validate."""
    cob = invalidate(node, comm_index)
    write(node, map_index, 0, 0)
    for sub, word in enumerate(entries, start=1):
        write(node, map_index, sub, word)
    write(node, map_index, 0, len(entries))
    write(node, comm_index, 1, cob & ~0x8000_0000)


def test_tpdo_remapped_by_sdo_sends_the_new_layout_on_sync(cell):
    node = cell.node
    write(node, AX0_PROFILE_VELOCITY, 0, 12_345)
    write(node, 0x2100, 1, 0x05)
    remap(node, 0x1800, 0x1A00, [0x6081_0020, 0x6041_0010, 0x2100_0108])
    assert [read(node, 0x1A00, s) for s in range(4)] == [3, 0x6081_0020, 0x6041_0010, 0x2100_0108]
    start = cell.mark()
    cell.sync(2)
    assert cell.sent(TPDO_IDS[0], since=start) == [], "no PDOs in pre-operational"
    cell.nmt(NmtCommand.START, NODE)
    start = cell.mark()
    cell.sync(3)
    frames = cell.sent(TPDO_IDS[0], since=start)
    assert len(frames) == 3, "transmission type 1: one TPDO per SYNC"
    for frame in frames:
        assert len(frame.data) == 7
        velocity, statusword, mask = struct.unpack("<IHB", frame.data)
        assert velocity == 12_345 and mask == 0x05
        assert State.from_statusword(statusword) is State.SWITCH_ON_DISABLED
        assert statusword == read(node, AX0_STATUSWORD)
    assert [f.t_us for f in frames] == [3000, 4000, 5000]


def test_tpdo_follows_the_mapped_value_after_remap(cell):
    node = cell.node
    remap(node, 0x1801, 0x1A01, [0x6081_0020])
    cell.nmt(NmtCommand.START, NODE)
    for value in (5, 777, 24_000_000):
        write(node, AX0_PROFILE_VELOCITY, 0, value)
        start = cell.mark()
        cell.sync()
        (frame,) = cell.sent(TPDO_IDS[1], since=start)
        assert frame.data == struct.pack("<I", value)


def test_rpdo_remapped_by_sdo_takes_effect_at_the_next_sync(cell):
    node = cell.node
    remap(node, 0x1400, 0x1600, [0x6081_0020, 0x2100_0108])
    cell.nmt(NmtCommand.START, NODE)
    cell.send(0x200 + NODE, struct.pack("<IB", 54_321, 0x03))
    assert read(node, AX0_PROFILE_VELOCITY) == 10_000, "synchronous RPDO: not before SYNC"
    assert read(node, 0x2100, 1) == 0
    cell.sync()
    assert read(node, AX0_PROFILE_VELOCITY) == 54_321
    assert read(node, 0x2100, 1) == 0x03
    assert cell.side.dispatcher.handler_errors == []


def test_rpdo_shorter_than_its_mapping_is_refused_with_emcy_0x8210(cell):
    node = cell.node
    remap(node, 0x1400, 0x1600, [0x6081_0020, 0x2100_0108])
    cell.nmt(NmtCommand.START, NODE)
    start = cell.mark()
    cell.send(0x200 + NODE, struct.pack("<I", 54_321))  # 4 of 5 bytes
    cell.sync()
    assert read(node, AX0_PROFILE_VELOCITY) == 10_000
    codes = [emcy_fields(f.data)[0] for f in cell.sent(EMCY, since=start)]
    assert codes == [0x8210]


def test_rpdo_value_outside_the_eds_limits_is_not_applied(cell):
    node = cell.node
    remap(node, 0x1400, 0x1600, [0x6081_0020, 0x2100_0108])
    cell.nmt(NmtCommand.START, NODE)
    cell.send(0x200 + NODE, struct.pack("<IB", 0, 0x02))  # velocity 0 < low limit 5
    cell.sync()
    assert read(node, AX0_PROFILE_VELOCITY) == 10_000
    assert read(node, 0x2100, 1) == 0x02, "the other, valid, object of the RPDO is applied"
    cell.send(0x200 + NODE, struct.pack("<IB", 24_000_001, 0x01))
    cell.sync()
    assert read(node, AX0_PROFILE_VELOCITY) == 10_000


def test_rpdo_is_ignored_outside_operational(cell):
    cell.send(0x200 + NODE, struct.pack("<HHHH", 0x06, 0x06, 0x06, 0x06))
    cell.sync()
    assert read(cell.node, p.CONTROLWORD) == 0


# =========================================================================================
# NMT (CiA 301 §7.2.8.3) and boot-up
# =========================================================================================
def test_boot_up_frame_0x700_plus_id_with_byte_0_at_power_on(cell3):
    boot = [f for f in cell3.sent() if 0x700 < f.can_id < 0x780]
    assert [(f.t_us, f.can_id, f.data) for f in boot] == [
        (0, 0x704, b"\x00"),
        (0, 0x705, b"\x00"),
        (0, 0x706, b"\x00"),
    ]
    assert all(card.nmt_state == NmtState.PRE_OPERATIONAL for card in cell3.cards.values())


@pytest.mark.parametrize("command", [NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION])
def test_reset_sends_boot_up_and_enters_pre_operational(cell, command):
    cell.nmt(NmtCommand.START, NODE)
    cell.sync(5)
    start = cell.mark()
    cell.nmt(command, NODE)
    assert [(f.can_id, f.data) for f in cell.sent(since=start)] == [(HEARTBEAT, b"\x00")]
    assert cell.card.nmt_state == NmtState.PRE_OPERATIONAL
    start = cell.mark()
    cell.sync(100)
    assert [(f.t_us, f.data) for f in cell.sent(HEARTBEAT, since=start)] == [
        (105_000, bytes((NmtState.PRE_OPERATIONAL,)))
    ], "heartbeat restarts at the boot-up"


@pytest.mark.parametrize(
    "command, state",
    [
        (NmtCommand.START, NmtState.OPERATIONAL),
        (NmtCommand.STOP, NmtState.STOPPED),
        (NmtCommand.ENTER_PRE_OPERATIONAL, NmtState.PRE_OPERATIONAL),
    ],
)
def test_nmt_command_for_own_id_changes_only_that_node(cell3, command, state):
    cell3.nmt(NmtCommand.START, 0)  # all operational first, so every command changes state
    if command == NmtCommand.START:
        cell3.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 0)
    before = {nid: card.nmt_state for nid, card in cell3.cards.items()}
    cell3.nmt(command, 5)
    assert cell3.cards[5].nmt_state == state
    assert cell3.cards[4].nmt_state == before[4] and cell3.cards[6].nmt_state == before[6]
    start = cell3.mark()
    cell3.sync(100)
    assert cell3.sent(0x705, since=start)[-1].data == bytes((state,))


@pytest.mark.parametrize(
    "command, state",
    [
        (NmtCommand.START, NmtState.OPERATIONAL),
        (NmtCommand.STOP, NmtState.STOPPED),
        (NmtCommand.ENTER_PRE_OPERATIONAL, NmtState.PRE_OPERATIONAL),
    ],
)
def test_nmt_broadcast_changes_every_node(cell3, command, state):
    if command == NmtCommand.ENTER_PRE_OPERATIONAL:
        cell3.nmt(NmtCommand.START, 0)
    cell3.nmt(command, 0)
    assert {card.nmt_state for card in cell3.cards.values()} == {state}


def test_nmt_frames_of_wrong_length_or_for_other_nodes_are_ignored(cell):
    for frame in (b"\x01", b"\x01\x04\x00", b"", b"\x01\x05", b"\x01\x7f", b"\x33\x04"):
        cell.send(0x000, frame)
        assert cell.card.nmt_state == NmtState.PRE_OPERATIONAL, frame.hex()
    assert cell.side.dispatcher.handler_errors == []


def test_stopped_node_ignores_sdo_sends_no_pdos_and_keeps_heartbeat_0x04(cell):
    cell.nmt(NmtCommand.START, NODE)
    cell.sync()
    cell.nmt(NmtCommand.STOP, NODE)
    assert cell.sdo_raw(upload_request(0x1000, 0)) is None, "SDO is not served in stopped"
    start = cell.mark()
    cell.sync(200)
    sent = cell.sent(since=start)
    assert [f for f in sent if f.can_id in TPDO_IDS] == []
    assert [(f.t_us, f.can_id, f.data) for f in sent] == [
        (100_000, HEARTBEAT, b"\x04"),
        (200_000, HEARTBEAT, b"\x04"),
    ]
    start = cell.mark()
    cell.card.inject("driver_alarm", axis=0)
    assert cell.sent(EMCY, since=start) == [], "no EMCY in stopped"
    cell.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, NODE)
    assert read(cell.node, 0x1000) == p.DEVICE_TYPE_MULTIPLE


def test_reset_communication_restores_communication_defaults_and_keeps_application_values(cell):
    node = cell.node
    write(node, 0x1017, 0, 50)
    write(node, 0x1016, 1, (5 << 16) | 200)
    write(node, 0x1800, 5, 7)
    remap(node, 0x1801, 0x1A01, [0x6081_0020])
    write(node, AX0_PROFILE_VELOCITY, 0, 12_345)
    write(node, 0x2001, 1, 400)
    write(node, p.MODES_OF_OPERATION, 0, 3)
    cell.nmt(NmtCommand.RESET_COMMUNICATION, NODE)
    assert read(node, 0x1017) == 100
    assert read(node, 0x1016, 1) == 0
    assert read(node, 0x1800, 5) == 0
    assert [read(node, 0x1A01, s) for s in range(3)] == [2, 0x6064_0020, 0x6864_0020]
    assert read(node, 0x1018, 4) == NODE, "the serial number stays the node's"
    assert read(node, AX0_PROFILE_VELOCITY) == 12_345
    assert read(node, 0x2001, 1) == 400
    assert read(node, p.MODES_OF_OPERATION) == 3
    start = cell.mark()
    cell.sync(100)
    assert [f.t_us for f in cell.sent(HEARTBEAT, since=start)] == [100_000]


def test_reset_node_restores_every_default(cell):
    node = cell.node
    write(node, 0x1017, 0, 50)
    write(node, AX0_PROFILE_VELOCITY, 0, 12_345)
    write(node, 0x2001, 1, 400)
    write(node, p.MODES_OF_OPERATION, 0, 3)
    cell.nmt(NmtCommand.RESET_NODE, NODE)
    assert read(node, 0x1017) == 100
    assert read(node, AX0_PROFILE_VELOCITY) == 10_000
    assert read(node, 0x2001, 1) == 200
    assert read(node, p.MODES_OF_OPERATION) == 0
    assert read(node, 0x1018, 4) == NODE
    store = cell.card.store
    for key, entry in store.entries.items():
        if entry.access_type in ("rw", "wo") and key != (0x1018, 4):
            assert store.get(*key) == store.default_of(entry), f"0x{key[0]:04X}:{key[1]}"


# =========================================================================================
# Heartbeat producer and consumer, EMCY
# =========================================================================================
def test_heartbeat_every_100_syncs_of_1ms_exactly(cell):
    assert read(cell.node, 0x1017) == 100
    start = cell.mark()
    cell.sync(1000)
    beats = cell.sent(HEARTBEAT, since=start)
    assert [f.t_us for f in beats] == [100_000 * k for k in range(1, 11)]
    assert {f.data for f in beats} == {bytes((NmtState.PRE_OPERATIONAL,))}
    syncs = [i for i, f in enumerate(cell.frames[start:]) if f.can_id == 0x080]
    beat_at = [i for i, f in enumerate(cell.frames[start:]) if f.can_id == HEARTBEAT]
    after_sync = [sum(1 for s in syncs if s < i) for i in beat_at]
    assert after_sync == [100 * k for k in range(1, 11)], "the 100th, 200th ... SYNC"


def test_heartbeat_period_written_by_sdo_counts_from_the_write(cell):
    cell.sync(30)
    write(cell.node, 0x1017, 0, 25)
    start = cell.mark()
    cell.sync(100)
    assert [f.t_us for f in cell.sent(HEARTBEAT, since=start)] == [55_000, 80_000, 105_000, 130_000]
    write(cell.node, 0x1017, 0, 0)
    start = cell.mark()
    cell.sync(300)
    assert cell.sent(HEARTBEAT, since=start) == [], "0 disables the heartbeat"


def test_missed_heartbeat_raises_emcy_0x8130_after_the_consumer_time(cell3):
    consumer, producer = cell3.nodes[4], cell3.nodes[5]
    write(consumer, 0x1016, 1, (5 << 16) | 150)
    start = cell3.mark()
    cell3.sync(250)  # heartbeats of node 5 at 100 and 200 ms
    assert [f.t_us for f in cell3.sent(0x705, since=start)] == [100_000, 200_000]
    write(producer, 0x1017, 0, 0)
    cell3.sync(200)
    emcys = cell3.sent(EMCY, since=start)
    assert len(emcys) == 1
    code, register, manufacturer = emcy_fields(emcys[0].data)
    assert code == 0x8130
    assert register & 0x11 == 0x11, "generic and communication error bits"
    assert manufacturer[0] == 5, "the lost node (manufacturer-specific byte)"
    assert 350_000 < emcys[0].t_us <= 352_000, "150 ms after the last heartbeat"
    assert read(consumer, 0x1001) & 0x11 == 0x11
    assert read(consumer, 0x1003, 0) == 1
    assert read(consumer, 0x1003, 1) & 0xFFFF == 0x8130
    assert cell3.sent(0x085, since=start) == [] and cell3.sent(0x086, since=start) == []


def test_heartbeat_consumer_is_quiet_while_heartbeats_arrive(cell3):
    write(cell3.nodes[4], 0x1016, 1, (5 << 16) | 150)
    write(cell3.nodes[4], 0x1016, 2, (6 << 16) | 101)
    start = cell3.mark()
    cell3.sync(2000)
    assert cell3.sent(EMCY, since=start) == []
    assert read(cell3.nodes[4], 0x1001) == 0


def test_driver_alarm_sends_emcy_0x2310_on_0x080_plus_id(cell):
    start = cell.mark()
    cell.card.inject("driver_alarm", axis=0)
    (frame,) = cell.sent(EMCY, since=start)
    code, register, manufacturer = emcy_fields(frame.data)
    assert code == 0x2310
    assert register & 0x03 == 0x03, "generic and current error bits"
    assert manufacturer[0] == 0, "axis 0"
    assert read(cell.node, 0x1001) == register
    assert read(cell.node, 0x1003, 0) == 1
    assert read(cell.node, 0x1003, 1) & 0xFFFF == 0x2310
    assert State.from_statusword(read(cell.node, AX0_STATUSWORD)) in (
        State.FAULT,
        State.FAULT_REACTION_ACTIVE,
    )
    write(cell.node, 0x1003, 0, 0)  # clearing the history
    assert [read(cell.node, 0x1003, s) for s in range(3)] == [0, 0, 0]


def test_emcy_history_keeps_the_newest_error_first(cell):
    cell.card.inject("driver_alarm", axis=0)
    cell.card.inject("driver_alarm", axis=1)
    assert read(cell.node, 0x1003, 0) == 2
    assert read(cell.node, 0x1003, 1) >> 16 == 1, "newest: axis 1"
    assert read(cell.node, 0x1003, 2) >> 16 == 0


def test_heartbeat_consumer_waits_for_the_first_heartbeat_of_an_absent_node(cell3):
    write(cell3.nodes[4], 0x1016, 1, (9 << 16) | 150)  # node 9 is not on the bus
    start = cell3.mark()
    cell3.sync(1000)
    assert cell3.sent(EMCY, since=start) == []


# =========================================================================================
# More SDO and PDO behaviour
# =========================================================================================
def test_expedited_download_without_size_takes_the_object_size(cell):
    response = cell.sdo_raw(struct.pack("<BHB", 0x22, 0x1017, 0) + b"\x32\x00\xaa\xbb")
    assert response[0] == 0x60 and response[1:4] == b"\x17\x10\x00"
    assert cell.card.store.get(0x1017, 0) == 50


def test_upload_of_a_word_is_expedited_with_its_size(cell):
    response = cell.sdo_raw(upload_request(0x1017, 0))
    assert response[0] == 0x4B, "expedited, size indicated, 2 bytes"
    assert response[1:6] == b"\x17\x10\x00\x64\x00"


def enable_tpdo4(node, transmission_type: int, event_ms: int = 0, inhibit_100us: int = 0):
    """TPDO4 (modes of operation display of the 4 axes) starts invalid: configure, validate."""
    cob = read(node, 0x1803, 1)
    assert cob & 0x8000_0000
    write(node, 0x1803, 2, transmission_type)
    write(node, 0x1803, 3, inhibit_100us)
    write(node, 0x1803, 5, event_ms)
    write(node, 0x1803, 1, cob & ~0x8000_0000)


def test_event_driven_tpdo_is_sent_on_change_and_by_its_event_timer(cell):
    enable_tpdo4(cell.node, 254, event_ms=10)
    cell.nmt(NmtCommand.START, NODE)
    start = cell.mark()
    cell.sync(30)
    assert [f.t_us for f in cell.sent(TPDOS[3], since=start)] == [1000, 11000, 21000]
    write(cell.node, p.MODES_OF_OPERATION, 0, 3)
    cell.sync(15)
    frames = cell.sent(TPDOS[3], since=start)[3:]
    assert [(f.t_us, f.data) for f in frames] == [
        (31000, b"\x03\x00\x00\x00"),
        (41000, b"\x03\x00\x00\x00"),
    ]


def test_event_driven_tpdo_respects_its_inhibit_time(cell):
    enable_tpdo4(cell.node, 255, inhibit_100us=50)  # 5 ms
    cell.nmt(NmtCommand.START, NODE)
    start = cell.mark()
    for k in range(20):
        write(cell.node, p.MODES_OF_OPERATION, 0, (1, 3)[k % 2])
        cell.sync()
    times = [f.t_us for f in cell.sent(TPDOS[3], since=start)]
    assert len(times) >= 3
    assert all(b - a >= 5000 for a, b in zip(times, times[1:])), times


def test_acyclic_synchronous_tpdo_is_sent_at_sync_only_after_a_change(cell):
    enable_tpdo4(cell.node, 0)
    cell.nmt(NmtCommand.START, NODE)
    start = cell.mark()
    cell.sync(10)
    assert [f.t_us for f in cell.sent(TPDOS[3], since=start)] == [1000]
    write(cell.node, p.axis_index(p.MODES_OF_OPERATION, 1), 0, 6)
    assert [f.t_us for f in cell.sent(TPDOS[3], since=start)] == [1000], "not before SYNC"
    cell.sync(10)
    frames = cell.sent(TPDOS[3], since=start)
    assert [(f.t_us, f.data) for f in frames] == [(1000, bytes(4)), (11000, b"\x00\x06\x00\x00")]


def test_pdos_stop_when_the_node_leaves_operational(cell):
    cell.nmt(NmtCommand.START, NODE)
    start = cell.mark()
    cell.sync()
    assert {f.can_id for f in cell.sent(since=start)} >= set(TPDOS[:3])
    cell.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, NODE)
    start = cell.mark()
    cell.sync(50)
    assert [f for f in cell.sent(since=start) if f.can_id in TPDOS] == []


# --- EMCY COB-ID (0x1014) -------------------------------------------------------------------
def test_emcy_cob_id_with_bit_31_disables_emcy_and_a_new_id_is_used(cell):
    write(cell.node, 0x1014, 0, 0x8000_0000 | EMCY)
    start = cell.mark()
    cell.card.inject("driver_alarm", axis=0)
    assert cell.sent(since=start) == []
    write(cell.node, 0x1014, 0, 0x8000_00C0)  # the CAN-ID may change while invalid
    write(cell.node, 0x1014, 0, 0x0000_00C0)
    cell.card.inject("driver_alarm", axis=1)
    assert [emcy_fields(f.data)[0] for f in cell.sent(0x0C0, since=start)] == [0x2310]


@pytest.mark.parametrize(
    "word, code",
    [
        (0x2000_0084, SdoAbort.INVALID_VALUE),  # 29-bit CAN-ID
        (0x0000_0000 | 0x0C0, SdoAbort.CANNOT_STORE_DEVICE_STATE),  # CAN-ID change while valid
    ],
)
def test_bad_emcy_cob_id_is_refused(cell, word, code):
    assert aborted(lambda: write(cell.node, 0x1014, 0, word)) == code
    assert read(cell.node, 0x1014) == EMCY


def test_restricted_emcy_cob_id_is_refused_0x06090030(cell):
    write(cell.node, 0x1014, 0, 0x8000_0000 | EMCY)
    for can_id in (0x704, 0x584, 0x604, 0x7F, 0x6E5):
        assert aborted(lambda: write(cell.node, 0x1014, 0, can_id)) == SdoAbort.INVALID_VALUE
    assert read(cell.node, 0x1014) == 0x8000_0000 | EMCY


def test_resumed_heartbeat_resets_the_error_with_emcy_0x0000(cell3):
    consumer, producer = cell3.nodes[4], cell3.nodes[5]
    write(consumer, 0x1016, 1, (5 << 16) | 150)
    cell3.sync(250)
    write(producer, 0x1017, 0, 0)
    start = cell3.mark()
    cell3.sync(200)
    assert [emcy_fields(f.data)[0] for f in cell3.sent(EMCY, since=start)] == [0x8130]
    write(producer, 0x1017, 0, 100)  # node 5 beats again 100 ms later
    start = cell3.mark()
    cell3.sync(150)
    (reset,) = cell3.sent(EMCY, since=start)
    assert emcy_fields(reset.data) == (0x0000, 0x00, bytes(5))
    assert reset.t_us == cell3.sent(0x705, since=start)[0].t_us
    assert read(consumer, 0x1001) == 0
    assert read(consumer, 0x1003, 1) & 0xFFFF == 0x8130, "the history keeps the error"
    write(producer, 0x1017, 0, 0)  # and monitoring goes on: a second loss is reported again
    start = cell3.mark()
    cell3.sync(200)
    assert [emcy_fields(f.data)[0] for f in cell3.sent(EMCY, since=start)] == [0x8130]


def test_cleared_driver_alarm_and_fault_reset_send_emcy_0x0000(cell):
    cell.card.inject("driver_alarm", axis=0)
    cell.sync(10)
    cell.card.inject("clear_driver_alarm", axis=0)
    start = cell.mark()
    write(cell.node, p.CONTROLWORD, 0, 0x80)  # fault reset
    assert State.from_statusword(read(cell.node, AX0_STATUSWORD)) is State.SWITCH_ON_DISABLED
    assert [emcy_fields(f.data) for f in cell.sent(EMCY, since=start)] == [(0x0000, 0x00, bytes(5))]
    assert read(cell.node, 0x1001) == 0


def test_fault_reset_keeps_an_active_heartbeat_error(cell3):
    consumer, producer = cell3.nodes[4], cell3.nodes[5]
    write(consumer, 0x1016, 1, (5 << 16) | 150)
    cell3.sync(250)
    write(producer, 0x1017, 0, 0)
    cell3.sync(200)  # node 5 lost
    cell3.cards[4].inject("driver_alarm", axis=0)
    cell3.sync(10)
    cell3.cards[4].inject("clear_driver_alarm", axis=0)
    start = cell3.mark()
    write(consumer, p.CONTROLWORD, 0, 0x80)
    assert cell3.sent(EMCY, since=start) == [], "not error-free: node 5 is still lost"
    assert read(consumer, 0x1001) & 0x11 == 0x11
    write(producer, 0x1017, 0, 100)
    cell3.sync(150)
    assert emcy_fields(cell3.sent(EMCY, since=start)[-1].data)[0] == 0x0000
    assert read(consumer, 0x1001) == 0


def test_sdo_transfer_open_when_the_node_is_stopped_ends_without_a_frame(cell):
    assert cell.sdo_raw(initiate_segmented_download(0x1006, 0, 4))[0] == 0x60
    cell.nmt(NmtCommand.STOP, NODE)
    start = cell.mark()
    cell.sync(1100)  # longer than the SDO timeout
    assert cell.sent(SDO_TX, since=start) == [], "no SDO frame in stopped, not even an abort"
    cell.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, NODE)
    assert abort_code(cell.sdo_raw(download_segment(0, b"\x10\x27\0\0", last=True))) == (
        SdoAbort.INVALID_COMMAND_SPECIFIER
    ), "the transfer did not survive the stop"
    assert cell.card.store.get(0x1006, 0) == 1000


def test_synchronous_rpdo_received_before_leaving_operational_is_discarded(cell):
    cell.nmt(NmtCommand.START, NODE)
    cell.send(0x200 + NODE, struct.pack("<4H", 0x06, 0x06, 0x06, 0x06))
    cell.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, NODE)
    cell.sync()
    cell.nmt(NmtCommand.START, NODE)
    cell.sync()
    assert read(cell.node, p.CONTROLWORD) == 0, "stale RPDO data must not act later"
    assert State.from_statusword(read(cell.node, AX0_STATUSWORD)) is State.SWITCH_ON_DISABLED
    cell.send(0x200 + NODE, struct.pack("<4H", 0x06, 0x06, 0x06, 0x06))
    cell.sync()
    assert State.from_statusword(read(cell.node, AX0_STATUSWORD)) is State.READY_TO_SWITCH_ON


def test_pdo_with_no_mapped_objects_is_not_active(cell):
    remap(cell.node, 0x1800, 0x1A00, [])  # valid COB-ID, 0 objects: "PDO is not active"
    remap(cell.node, 0x1400, 0x1600, [])
    cell.nmt(NmtCommand.START, NODE)
    start = cell.mark()
    cell.send(0x200 + NODE, b"\x06\x00")
    cell.sync(3)
    assert cell.sent(TPDOS[0], since=start) == []
    assert len(cell.sent(TPDOS[1], since=start)) == 3, "the other TPDOs keep going"
    assert cell.sent(EMCY, since=start) == [], "a frame for an inactive RPDO is no length error"


def test_rpdo_deadline_miss_sends_emcy_8250_once_per_gap_and_resets_when_rpdos_return(cell):
    cell.node.sdo[0x1400][5].raw = 10  # RPDO1 deadline 10 ms
    cell.nmt(NmtCommand.START, 4)
    cell.sync(30)
    assert cell.sent(0x084) == []  # monitoring starts with the first reception
    mark = cell.mark()
    cell.send(0x204, bytes(8))  # RPDO1: four controlwords
    cell.sync(10)
    assert cell.sent(0x084, since=mark) == []  # a 10 ms gap is within the deadline
    cell.sync(10)
    emcys = cell.sent(0x084, since=mark)
    assert [struct.unpack_from("<HB", f.data) for f in emcys] == [(0x8250, 0x11)]
    assert emcys[0].data[3] == 1  # RPDO number
    assert emcys[0].t_us == cell.clock.now_us - 9_000  # the first cycle past 10 ms
    cell.sync(50)
    assert len(cell.sent(0x084, since=mark)) == 1  # once per gap
    cell.send(0x204, bytes(8))
    reset = cell.sent(0x084, since=mark)[-1]
    assert struct.unpack_from("<HB", reset.data) == (0x0000, 0x00)
    assert cell.node.sdo[0x1001].raw == 0
