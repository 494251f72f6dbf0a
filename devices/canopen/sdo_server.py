"""SDO server (CiA 301 §7.2.4): expedited, segmented and block download; expedited and segmented
upload.

One server channel per device on the default COB-IDs (0x600+ID requests,
0x580+ID responses). Every request ends in a response or an abort, never in
silence or an exception: a frame shorter than the 8 bytes every SDO frame
has (0x05040001, also for one with no command byte at all), an unknown
command specifier, a segment without a transfer or a wrong toggle bit each
get the abort code CiA 301 assigns. A transfer left open longer than
``SDO_TIMEOUT_US`` of device time is aborted with 0x05040000 (the spec leaves
the value to the device; 1 s is what common stacks use). Block upload is not
supported and answered with 0x05040001 (the spec makes it optional).

A request whose handling raised (a bug in the device's firmware, e.g. a
stored value that no longer fits its type) is answered with 0x08000000
(general error) before the exception goes on to the device's error state.
A transfer holds at most the size of its object (0x06070012, length too
high, as soon as a segment or block goes beyond it); an object of variable
size (strings, domains) takes at most :data:`MAX_TRANSFER_BYTES`
(0x05040005, out of memory).
"""

from __future__ import annotations

import struct
from typing import Callable

from devices.canopen.objects import ObjectStore
from hil.protocols.cia301 import SdoAbort, SdoAbortError, SdoCcs
from hil.protocols.crc import crc16_ccitt

SDO_TIMEOUT_US = 1_000_000
BLOCK_SIZE = 127  # segments per block the server accepts
MAX_TRANSFER_BYTES = 4096  # the server's buffer for objects of variable size
_HEADER = struct.Struct("<BHB")


class _Transfer:
    """An open segmented or block transfer."""

    __slots__ = (
        "kind",
        "index",
        "sub",
        "buffer",
        "size",
        "toggle",
        "last_us",
        "seqno",
        "crc",
        "done",
    )

    def __init__(self, kind: str, index: int, sub: int, size: int | None, now_us: int):
        self.kind = kind  # "download", "upload", "block"
        self.index, self.sub = index, sub
        self.buffer = bytearray()
        self.size = size
        self.toggle = 0
        self.last_us = now_us
        self.seqno = 0
        self.crc = False
        self.done = False


class SdoServer:
    """Answers SDO requests against an :class:`ObjectStore`."""

    def __init__(
        self,
        store: ObjectStore,
        send: Callable[[bytes], None],
        now_us: Callable[[], int],
        allowed: Callable[[], bool],
    ):
        self.store = store
        self._send = send
        self._now_us = now_us
        self._allowed = allowed  # False in NMT stopped: requests are ignored
        self.transfer: _Transfer | None = None

    # --- entry points -----------------------------------------------------------
    def on_request(self, data: bytes) -> None:
        if not self._allowed():
            return
        try:
            self._request(data)
        except Exception:
            transfer, self.transfer = self.transfer, None
            if transfer is not None:
                index, sub = transfer.index, transfer.sub
            elif len(data) >= 4:
                _, index, sub = _HEADER.unpack_from(bytes(data))
            else:
                index = sub = 0
            self._abort(index, sub, SdoAbort.GENERAL_ERROR)
            raise

    def _request(self, data: bytes) -> None:
        frame = bytes(data).ljust(8, b"\0")
        transfer = self.transfer
        if len(data) < 8:
            self._malformed(bytes(data), frame)
            return
        if transfer is not None and transfer.kind == "block" and not transfer.done:
            self._block_segment(transfer, frame)
            return
        cmd = frame[0]
        ccs = cmd >> 5
        _, index, sub = _HEADER.unpack_from(frame)
        try:
            if ccs == SdoCcs.INITIATE_DOWNLOAD:
                self._initiate_download(cmd, index, sub, frame)
            elif ccs == SdoCcs.DOWNLOAD_SEGMENT:
                self._download_segment(cmd, frame)
            elif ccs == SdoCcs.INITIATE_UPLOAD:
                self._initiate_upload(index, sub)
            elif ccs == SdoCcs.UPLOAD_SEGMENT:
                self._upload_segment(cmd)
            elif ccs == SdoCcs.ABORT:
                self.transfer = None
            elif ccs == SdoCcs.BLOCK_DOWNLOAD:
                self._block_download_command(cmd, index, sub, frame)
            else:
                raise SdoAbortError(SdoAbort.INVALID_COMMAND_SPECIFIER)
        except SdoAbortError as err:
            where = self.transfer or _Transfer("", index, sub, None, 0)
            if ccs in (SdoCcs.INITIATE_DOWNLOAD, SdoCcs.INITIATE_UPLOAD):
                where = _Transfer("", index, sub, None, 0)
            self.transfer = None
            self._abort(where.index, where.sub, err.code)

    def _malformed(self, data: bytes, frame: bytes) -> None:
        """An SDO frame is 8 bytes (DLC 8); a shorter one is answered with 0x05040001.

        A short client abort (outside a block download, where byte 0 is a
        sequence number) still just ends the transfer: aborts are never answered.
        """
        transfer = self.transfer
        in_block = transfer is not None and transfer.kind == "block" and not transfer.done
        self.transfer = None
        if data and data[0] >> 5 == SdoCcs.ABORT and not in_block:
            return
        if transfer is not None:
            index, sub = transfer.index, transfer.sub
        elif len(data) >= 4:
            _, index, sub = _HEADER.unpack_from(frame)
        else:
            index = sub = 0
        self._abort(index, sub, SdoAbort.INVALID_COMMAND_SPECIFIER)

    def check_timeout(self, now_us: int) -> None:
        transfer = self.transfer
        if transfer is not None and now_us - transfer.last_us > SDO_TIMEOUT_US:
            self.transfer = None
            self._abort(transfer.index, transfer.sub, SdoAbort.TIMED_OUT)

    def reset(self) -> None:
        self.transfer = None

    # --- download ---------------------------------------------------------------
    def _initiate_download(self, cmd: int, index: int, sub: int, frame: bytes) -> None:
        self.transfer = None
        entry = self.store.lookup(index, sub)
        if entry.access_type in ("ro", "const"):
            raise SdoAbortError(SdoAbort.WRITE_OF_READ_ONLY)
        expedited, size_indicated = cmd & 0x02, cmd & 0x01
        if expedited:
            if size_indicated:
                payload = frame[4 : 8 - ((cmd >> 2) & 0x3)]
            else:
                bits = self.store.size_bits(index, sub)
                payload = frame[4 : 4 + bits // 8] if bits and bits <= 32 else frame[4:8]
            self.store.write_bytes(index, sub, payload)
            self._respond(0x60, index, sub)
            return
        size = struct.unpack_from("<I", frame, 4)[0] if size_indicated else None
        bits = self.store.size_bits(index, sub)
        if size is not None and bits is not None:
            if size > bits // 8:
                raise SdoAbortError(SdoAbort.LENGTH_TOO_HIGH)
            if size < bits // 8:
                raise SdoAbortError(SdoAbort.LENGTH_TOO_LOW)
        self._check_capacity(index, sub, size or 0)
        self.transfer = _Transfer("download", index, sub, size, self._now_us())
        self._respond(0x60, index, sub)

    def _download_segment(self, cmd: int, frame: bytes) -> None:
        transfer, toggle = self._segment_of("download", cmd)
        transfer.buffer += frame[1 : 8 - ((cmd >> 1) & 0x7)]
        transfer.last_us = self._now_us()
        self._check_capacity(transfer.index, transfer.sub, len(transfer.buffer))
        if transfer.size is not None and len(transfer.buffer) > transfer.size:
            raise SdoAbortError(SdoAbort.LENGTH_TOO_HIGH)
        if cmd & 0x01:  # last segment
            if transfer.size is not None and len(transfer.buffer) != transfer.size:
                raise SdoAbortError(SdoAbort.LENGTH_MISMATCH)
            self.store.write_bytes(transfer.index, transfer.sub, bytes(transfer.buffer))
            self.transfer = None
        else:
            transfer.toggle ^= 1
        self._send(bytes((0x20 | (toggle << 4),)) + bytes(7))

    def _segment_of(self, kind: str, cmd: int) -> tuple[_Transfer, int]:
        """The open transfer a segment request belongs to, and its toggle bit (checked)."""
        transfer = self.transfer
        if transfer is None or transfer.kind != kind:
            raise SdoAbortError(SdoAbort.INVALID_COMMAND_SPECIFIER)
        toggle = (cmd >> 4) & 1
        if toggle != transfer.toggle:
            raise SdoAbortError(SdoAbort.TOGGLE_BIT_NOT_ALTERNATED)
        return transfer, toggle

    def _check_capacity(self, index: int, sub: int, n_bytes: int) -> None:
        """A transfer holds at most its object's size, or MAX_TRANSFER_BYTES if that varies."""
        bits = self.store.size_bits(index, sub)
        if bits is not None and n_bytes > bits // 8:
            raise SdoAbortError(SdoAbort.LENGTH_TOO_HIGH)
        if bits is None and n_bytes > MAX_TRANSFER_BYTES:
            raise SdoAbortError(SdoAbort.OUT_OF_MEMORY, f"at most {MAX_TRANSFER_BYTES} bytes")

    # --- upload -----------------------------------------------------------------
    def _initiate_upload(self, index: int, sub: int) -> None:
        self.transfer = None
        payload = self.store.read_bytes(index, sub)
        if 0 < len(payload) <= 4:
            cmd = 0x43 | ((4 - len(payload)) << 2)
            self._send(_HEADER.pack(cmd, index, sub) + payload.ljust(4, b"\0"))
            return
        transfer = _Transfer("upload", index, sub, len(payload), self._now_us())
        transfer.buffer = bytearray(payload)
        self.transfer = transfer
        self._send(_HEADER.pack(0x41, index, sub) + struct.pack("<I", len(payload)))

    def _upload_segment(self, cmd: int) -> None:
        transfer, toggle = self._segment_of("upload", cmd)
        chunk = bytes(transfer.buffer[:7])
        del transfer.buffer[:7]
        last = not transfer.buffer
        transfer.toggle ^= 1
        transfer.last_us = self._now_us()
        if last:
            self.transfer = None
        self._send(
            bytes(((toggle << 4) | ((7 - len(chunk)) << 1) | int(last),)) + chunk.ljust(7, b"\0")
        )

    # --- block download (CiA 301 §7.2.4.3.9-.14) -----------------------------------
    def _block_download_command(self, cmd: int, index: int, sub: int, frame: bytes) -> None:
        subcommand = cmd & 0x01
        transfer = self.transfer
        if subcommand == 0:  # initiate
            self.transfer = None
            entry = self.store.lookup(index, sub)
            if entry.access_type in ("ro", "const"):
                raise SdoAbortError(SdoAbort.WRITE_OF_READ_ONLY)
            size = struct.unpack_from("<I", frame, 4)[0] if cmd & 0x02 else None
            self._check_capacity(index, sub, size or 0)
            transfer = _Transfer("block", index, sub, size, self._now_us())
            transfer.crc = bool(cmd & 0x04)
            self.transfer = transfer
            self._send(_HEADER.pack(0xA4, index, sub) + bytes((BLOCK_SIZE, 0, 0, 0)))
            return
        if transfer is None or transfer.kind != "block" or not transfer.done:
            raise SdoAbortError(SdoAbort.INVALID_COMMAND_SPECIFIER)
        # end of block download: n bytes of the last segment carried no data
        unused = (cmd >> 2) & 0x7
        if unused:
            del transfer.buffer[-unused:]
        if transfer.crc:
            (crc,) = struct.unpack_from("<H", frame, 1)
            if crc != crc16_ccitt(bytes(transfer.buffer)):
                raise SdoAbortError(SdoAbort.CRC_ERROR)
        if transfer.size is not None and len(transfer.buffer) != transfer.size:
            raise SdoAbortError(SdoAbort.LENGTH_MISMATCH)
        self.store.write_bytes(transfer.index, transfer.sub, bytes(transfer.buffer))
        self.transfer = None
        self._send(bytes((0xA1,)) + bytes(7))

    def _block_segment(self, transfer: _Transfer, frame: bytes) -> None:
        seqno, last = frame[0] & 0x7F, frame[0] & 0x80
        if seqno == 0:  # no segment has sequence number 0: this is the client's abort
            self.transfer = None
            return
        transfer.last_us = self._now_us()
        if seqno == transfer.seqno + 1:
            transfer.buffer += frame[1:8]
            transfer.seqno = seqno
            try:  # the last segment may carry up to 6 bytes that the end frame drops
                self._check_capacity(transfer.index, transfer.sub, len(transfer.buffer) - 6)
            except SdoAbortError as err:
                self.transfer = None
                self._abort(transfer.index, transfer.sub, err.code)
                return
        if last or seqno == BLOCK_SIZE:
            self._send(bytes((0xA2, transfer.seqno, BLOCK_SIZE)) + bytes(5))
            if last and transfer.seqno == seqno:
                transfer.done = True
            transfer.seqno = 0

    # --- frames ---------------------------------------------------------------------
    def _respond(self, cmd: int, index: int, sub: int) -> None:
        self._send(_HEADER.pack(cmd, index, sub) + bytes(4))

    def _abort(self, index: int, sub: int, code: int) -> None:
        self._send(_HEADER.pack(0x80, index, sub) + struct.pack("<I", code))
