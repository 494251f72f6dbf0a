"""CRC-16-CCITT as CiA 301 uses it for SDO block transfer (§7.2.4.3.16).

Polynomial x^16 + x^12 + x^5 + 1 (0x1021), initial value 0, no reflection,
no final XOR (the "XMODEM" variant). CANopen Safety uses the same polynomial
for its SRDO configuration signatures.
"""

from __future__ import annotations


def _table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


_TABLE = _table()


def crc16_ccitt(data: bytes, crc: int = 0) -> int:
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[(crc >> 8) ^ byte]
    return crc
