"""The CANopen frame decoder used by ``hil dump`` and replay divergence reports."""

from __future__ import annotations

import struct

import pytest

from hil.protocols import cia301 as c
from hil.protocols.canopen_decode import CanopenDecoder


@pytest.fixture
def dec():
    return CanopenDecoder({4: "stepper_card"})


@pytest.mark.parametrize(
    "can_id, data, text",
    [
        (0x000, bytes((0x01, 0x04)), "NMT START node 4"),
        (0x000, bytes((0x81, 0x00)), "NMT RESET_NODE all nodes"),
        (0x080, b"", "SYNC"),
        (0x080, b"\x07", "SYNC counter=7"),
        (0x704, b"\x00", "boot-up node 4"),
        (0x704, b"\x05", "heartbeat node 4: OPERATIONAL"),
        (0x77F, b"\x7f", "heartbeat node 127: PRE_OPERATIONAL"),
        (
            0x084,
            c.emcy_frame(c.EmcyCode.PDO_LENGTH_ERROR, 0x11),
            "EMCY node 4: 0x8210 PDO_LENGTH_ERROR, error register 0x11",
        ),
        (
            0x084,
            c.emcy_frame(0x1234, 0x01, b"\x01\x02"),
            "EMCY node 4: 0x1234, error register 0x01, manufacturer 0102000000",
        ),
        (
            0x604,
            bytes((0x40, 0x41, 0x60, 0, 0, 0, 0, 0)),
            "SDO request to node 4: read 6041:00 Statusword (axis 0)",
        ),
        (
            0x584,
            bytes((0x4B, 0x41, 0x68, 0, 0x37, 0x06, 0, 0)),
            "SDO response from node 4: read 6841:00 Statusword (axis 1) = 0x0637",
        ),
        (
            0x584,
            bytes((0x4B, 0x3F, 0x60, 0)) + struct.pack("<I", 0xFF31),
            "SDO response from node 4: read 603F:00 Error code (axis 0) = 0xFF31",
        ),
        (
            0x604,
            bytes((0x23, 0x7A, 0x60, 0)) + struct.pack("<i", -4000),
            "SDO request to node 4: write 607A:00 Target position (axis 0) = -4000",
        ),
        (
            0x584,
            bytes((0x80, 0x7A, 0x60, 0)) + struct.pack("<I", c.SdoAbort.VALUE_TOO_HIGH),
            "SDO response from node 4: ABORT 607A:00 Target position (axis 0): 0x06090031 "
            "VALUE_TOO_HIGH",
        ),
        (
            0x604,
            bytes((0x80, 0x00, 0x20, 0x00)) + struct.pack("<I", 0x05040000),
            "SDO request to node 4: ABORT 2000:00 Axis 0 motor.Highest sub-index supported: "
            "0x05040000 TIMED_OUT",
        ),
        (
            0x584,
            bytes((0x80, 0, 0x50, 0)) + struct.pack("<I", 0x12345678),
            "SDO response from node 4: ABORT 5000:00: 0x12345678 unknown abort code",
        ),
        (
            0x184,
            bytes((0x37, 0x06, 0x37, 0x02, 0x40, 0x06, 0x31, 0x06)),
            "TPDO1 node 4: Statusword (axis 0)=0x0637, Statusword (axis 1)=0x0237, "
            "Statusword (axis 2)=0x0640, Statusword (axis 3)=0x0631",
        ),
        (0x185, b"\x01", "TPDO1 node 5 (mapping unknown)"),
        (0x7E5, b"", "not in the CANopen pre-defined connection set"),
    ],
)
def test_meaning(dec, can_id, data, text):
    assert dec.decode(can_id, data) == text


def test_short_pdo_and_flags(dec):
    assert dec.describe(0x184, b"\x37\x06") == (
        "TPDO1 node 4: Statusword (axis 0)=0x0637, ... (2 of 8 bytes)"
    )
    assert dec.describe(0x184, b"", remote=True).startswith("RTR TPDO1 node 4")
    assert dec.describe(0x184, b"\x00", extended=True) == "29-bit identifier (not CANopen)"


def sdo_write(index, sub, value, size=4):
    cmd = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    return (
        bytes((cmd,))
        + struct.pack("<HB", index, sub)
        + value.to_bytes(size, "little")
        + bytes(4 - size)
    )


def confirm(index, sub):
    return bytes((0x60,)) + struct.pack("<HB", index, sub) + bytes(4)


def test_a_confirmed_remap_is_followed_an_aborted_one_is_not(dec):
    def remap(cob_id, entries, answer=confirm):
        steps = [(0x1801, 1, cob_id | c.COB_ID_INVALID), (0x1A01, 0, 0)]
        steps += [(0x1A01, k + 1, e) for k, e in enumerate(entries)]
        steps += [(0x1A01, 0, len(entries)), (0x1801, 1, cob_id)]
        for index, sub, value in steps:
            dec.decode(
                0x604, sdo_write(index, sub, value, 1 if sub == 0 and index == 0x1A01 else 4)
            )
            dec.decode(0x584, answer(index, sub))

    remap(0x1C4, [0x607A0020])  # TPDO2 now on 0x1C4 with one target position
    assert dec.describe(0x1C4, struct.pack("<i", 123)) == (
        "TPDO2 node 4: Target position (axis 0)=123"
    )
    assert dec.describe(0x284, bytes(8)) == "TPDO2 node 4 (mapping unknown)"  # old COB-ID
    abort = lambda i, s: bytes((0x80,)) + struct.pack("<HBI", i, s, 0x08000022)  # noqa: E731
    remap(0x1D4, [0x60640020], answer=abort)
    assert dec.describe(0x1C4, struct.pack("<i", 5)) == "TPDO2 node 4: Target position (axis 0)=5"


def test_segmented_and_block_transfers(dec):
    assert dec.decode(0x604, bytes((0x21, 0x08, 0x10, 0, 20, 0, 0, 0))) == (
        "SDO request to node 4: initiate segmented write 1008:00 Manufacturer device name "
        "(20 bytes)"
    )
    assert dec.decode(0x604, bytes((0x00,)) + b"abcdefg") == (
        "SDO request to node 4: write segment t=0, 7 bytes 61626364656667"
    )
    assert dec.decode(0x584, bytes((0x41, 0x08, 0x10, 0, 9, 0, 0, 0))) == (
        "SDO response from node 4: read 1008:00 Manufacturer device name: segmented, 9 bytes"
    )
    assert dec.decode(0x584, bytes((0x0B,)) + b"ab\0\0\0\0\0") == (
        "SDO response from node 4: read segment of 1008:00 Manufacturer device name t=0, "
        "2 bytes (last) 6162"
    )
    assert dec.decode(0x604, bytes((0xC6, 0x00, 0x20, 0x01, 8, 0, 0, 0))).startswith(
        "SDO request to node 4: block write initiate 2000:01"
    )
    assert dec.decode(0x584, bytes((0xA4, 0x00, 0x20, 0x01, 127, 0, 0, 0))) == (
        "SDO response from node 4: block write initiate 2000:01 Axis 0 motor.Steps per "
        "revolution OK, blksize 127"
    )
    assert dec.decode(0x604, bytes((0x01,)) + bytes(7)) == "SDO request to node 4: block segment 1"
    assert dec.decode(0x604, bytes((0x82,)) + bytes(7)) == (
        "SDO request to node 4: block segment 2 (last)"
    )
    assert dec.decode(0x584, bytes((0xA2, 2, 127, 0, 0, 0, 0, 0))) == (
        "SDO response from node 4: block write ack seq 2, blksize 127"
    )
    assert dec.decode(0x604, bytes((0xC1, 0, 0, 0, 0, 0, 0, 0))) == (
        "SDO request to node 4: block write end"
    )
