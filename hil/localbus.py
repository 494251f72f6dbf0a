"""The local bus: a cross-process CAN bus on loopback TCP that needs no root and no kernel module.

``hil up`` (default bus ``local:cell``) serves its device side's bus on
127.0.0.1:29536, socketcand's well-known port, speaking socketcand's raw mode
(https://github.com/linux-can/socketcand, doc/protocol.md). Any python-can
program joins it:

- with this project's interface (entry point ``hil_local``, or the bus spec
  ``local:<channel>`` in every hil command and :func:`hil.bus.open_network`):
  ``can.Bus(interface="hil_local", channel="cell")``;
- with python-can's own ``socketcand`` interface, no code of ours:
  ``can.Bus(interface="socketcand", host="127.0.0.1", port=29536, channel="cell")``;
- with any other socketcand client.

Wire protocol (ASCII, one element per ``< ... >``): the server greets ``< hi >``;
the client sends ``< open <channel> >`` (answered ``< ok >``, or ``< error ... >``
for a channel this server does not serve) and ``< rawmode >`` (``< ok >``). Then
the server sends ``< frame <id> <sec>.<usec> <data hex> >`` for every frame on
the bus (3 hex digits for an 11-bit ID, 8 for a 29-bit one) and the client sends
``< send <id> <dlc> <byte> ... >``. Malformed elements get ``< error ... >`` and
are dropped (answered ``< error ... >`` during the handshake, logged in raw mode,
where python-can's socketcand client would misread an error element as a CAN
error frame); the connection stays open.

Semantics are a CAN bus's: a frame one member sends reaches every other member
(the daemon's devices and the other clients), never its sender, in the order the
server received it. The server holds each client's outgoing frames in a bounded
queue (``CLIENT_QUEUE_FRAMES``); a client that falls that far behind is
disconnected with a log line rather than stalling the daemon (a real bus cannot
wait for one slow node either). python-can's socketcand client reads its
handshake replies with exact comparisons, so the ``< ok >`` to rawmode goes out
alone and the frames queued for the client from that moment follow it
``RAWMODE_SETTLE_S`` later (queued, not lost).
"""

from __future__ import annotations

import collections
import logging
import select
import socket
import struct
import threading
import time

import can

from hil.inproc import InprocBus

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536  # socketcand's default port
LOOPBACK = "127.0.0.1"
CLIENT_QUEUE_FRAMES = 200_000
RAWMODE_SETTLE_S = 0.05
MAX_ELEMENT = 200  # longest element accepted (a 64-byte FD frame as "< send ... >" is ~210)


class LocalBusError(can.CanInitializationError):
    """The local bus cannot be joined or served (one line, says what to do)."""


# --- codec -------------------------------------------------------------------------------
def frame_element(msg: can.Message) -> bytes:
    """``< frame ... >`` for a message (what the server sends)."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    stamp = msg.timestamp or time.time()
    return f"< frame {can_id} {stamp:.6f} {bytes(msg.data).hex().upper()} >".encode()


def send_element(msg: can.Message) -> bytes:
    """``< send ... >`` for a message (what a client sends)."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    data = bytes(msg.data)
    return f"< send {can_id} {len(data):X} {' '.join(f'{b:02X}' for b in data)} >".encode()


def parse_send(words: list[str]) -> can.Message:
    """The message of a ``send`` element's words (after ``send``); ValueError when malformed."""
    if len(words) < 2:
        raise ValueError("send needs an ID and a DLC")
    id_text, dlc_text, data_words = words[0], words[1], words[2:]
    if len(id_text) not in (3, 8):
        raise ValueError(f"ID {id_text!r}: 3 hex digits (11-bit) or 8 (29-bit)")
    can_id, dlc = int(id_text, 16), int(dlc_text, 16)
    extended = len(id_text) == 8
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"ID {id_text} out of range")
    if not 0 <= dlc <= 8 or len(data_words) != dlc:
        raise ValueError(f"DLC {dlc_text} with {len(data_words)} data bytes (0..8, equal)")
    data = bytes(int(w, 16) for w in data_words)
    if any(len(w) > 2 for w in data_words):
        raise ValueError("data bytes are 1 or 2 hex digits")
    return can.Message(arbitration_id=can_id, is_extended_id=extended, data=data)


def parse_frame(words: list[str]) -> can.Message:
    """The message of a ``frame`` element's words (after ``frame``)."""
    if len(words) not in (2, 3) or len(words[0]) not in (3, 8):
        raise ValueError("frame needs an ID, a time stamp and data")
    data = bytes.fromhex(words[2]) if len(words) == 3 else b""
    return can.Message(
        arbitration_id=int(words[0], 16),
        is_extended_id=len(words[0]) == 8,
        timestamp=float(words[1]),
        data=data,
        is_rx=True,
    )


class ElementReader:
    """Splits a byte stream into ``< ... >`` elements (bounded: junk is dropped, not kept)."""

    def __init__(self):
        self.buffer = b""

    def feed(self, chunk: bytes) -> list[str]:
        self.buffer += chunk
        elements = []
        while True:
            start = self.buffer.find(b"<")
            if start < 0:
                self.buffer = b""
                break
            end = self.buffer.find(b">", start)
            if end < 0:
                self.buffer = self.buffer[start:]
                if len(self.buffer) > MAX_ELEMENT:
                    self.buffer = b""
                break
            elements.append(self.buffer[start + 1 : end].decode("ascii", "replace").strip())
            self.buffer = self.buffer[end + 1 :]
        return elements


# --- server ------------------------------------------------------------------------------
def _unread_bytes(sock: socket.socket) -> int:
    """Bytes waiting in the socket's receive queue (SIOCINQ/FIONREAD; 0 where unsupported)."""
    try:
        import fcntl
        import termios
    except ImportError:  # not POSIX
        return 0
    try:
        return struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0\0\0\0"))[0]
    except OSError:
        return 0


class _Client:
    def __init__(self, server: "LocalBusServer", sock: socket.socket, address):
        self.server, self.sock, self.address = server, sock, address
        self.queue: collections.deque[bytes] = collections.deque()
        self.ready = threading.Condition()
        self.raw = False  # in raw mode: sends accepted, frames delivered
        self.hold_until = 0.0
        self.opened = False
        self.closed = False
        self.read_us = 0  # real time: device time the latest chunk was read off the socket
        self.queued_bytes = 0  # and the bytes the socket still held then

    def push(self, element: bytes) -> None:
        with self.ready:
            if self.closed:
                return
            if len(self.queue) >= CLIENT_QUEUE_FRAMES:
                log.error(
                    "local bus: client %s is %d frames behind; disconnected",
                    self.address,
                    len(self.queue),
                )
                self.close_locked()
                return
            self.queue.append(element)
            self.ready.notify()

    def reply(self, text: str) -> None:
        with self.ready:
            self.queue.append(f"< {text} >".encode())
            self.ready.notify()

    def close_locked(self) -> None:
        self.closed = True
        self.ready.notify()

    def writer(self) -> None:
        while True:
            with self.ready:
                while not self.queue and not self.closed:
                    self.ready.wait()
                if self.closed:
                    break
                batch = b"".join(self.queue)
                self.queue.clear()
                hold_until = self.hold_until
            try:
                self.sock.sendall(batch)
            except OSError:
                break
            if hold_until:
                # the rawmode "< ok >" went out alone; frames queued meanwhile follow it later
                time.sleep(max(0.0, hold_until - time.monotonic()))
                with self.ready:
                    self.hold_until = 0.0
        self.server._drop(self)

    def reader(self) -> None:
        elements = ElementReader()
        try:
            while not self.closed:
                chunk = self.sock.recv(65536)
                if not chunk:
                    break
                account = self.server.account
                if account is not None:  # real time: when read, and what is still queued
                    self.read_us = account.clock.now_us
                    self.queued_bytes = _unread_bytes(self.sock)
                for element in elements.feed(chunk):
                    if self.closed:  # the server is closing: a queued backlog goes no further
                        break
                    self.handle(element)
        except OSError:
            pass
        with self.ready:
            self.close_locked()
        self.server._drop(self)

    def handle(self, element: str) -> None:
        words = element.split()
        if not words:
            return self.reply("error empty element")
        command = words[0]
        if self.raw and command == "send":
            try:
                msg = parse_send(words[1:])
            except ValueError as err:
                # no "< error >" reply in raw mode: python-can's socketcand client would take
                # it for a CAN error frame and fail to parse it
                log.warning(
                    "local bus: client %s: bad send element %r: %s", self.address, element, err
                )
                return None
            self.server.from_client(self, msg)
        elif command == "open" and len(words) == 2:
            if words[1] != self.server.channel:
                return self.reply(
                    f"error no channel {words[1]}; this server serves {self.server.channel}"
                )
            self.opened = True
            self.reply("ok")
        elif command == "rawmode" and self.opened:
            with self.ready:
                self.queue.append(b"< ok >")
                self.hold_until = time.monotonic() + RAWMODE_SETTLE_S
                self.ready.notify()
            self.raw = True
            self.server._join(self)
        elif command == "echo":
            self.reply("echo")
        else:
            self.reply(f"error unknown or unsupported command {command}")


class LocalBusServer:
    """Serves one in-process channel (the daemon's device side) to TCP clients on loopback."""

    def __init__(self, channel: str, port: int = DEFAULT_PORT, host: str = LOOPBACK):
        self.channel = channel
        self.bus = InprocBus(f"local:{channel}")  # the server's own member of the channel
        #: real time: the device side's :class:`hil.clock.Ticker`, told when each client
        #: frame was read and how much was still queued (the daemon sets it), so a backlog
        #: in the connection shows in the real-time account; None: not accounted
        self.account = None
        self.bus.on_frame = self._from_devices
        self.bus.on_data = self._data_from_devices  # device data frames: no can.Message
        #: the clients joined, as a tuple replaced under the lock on join and drop (the
        #: per-frame path reads it without taking the lock)
        self.members: tuple[_Client, ...] = ()
        self._lock = threading.Lock()
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as err:
            self._listener.close()
            self.bus.shutdown()
            raise LocalBusError(
                f"local:{channel}: cannot listen on {host}:{port}: "
                f"{err.strerror or err} (another `hil up`? pick another "
                f"port with --bus local:{channel}@PORT)"
            ) from err
        self._listener.listen(16)
        self.address = self._listener.getsockname()
        self._stop = threading.Event()
        # the accept loop sleeps until a connection or close() writes here (no polling)
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread = threading.Thread(target=self._accept_loop, name="hil-localbus", daemon=True)
        self._thread.start()

    def device_bus(self) -> InprocBus:
        """A bus for the device side: a member of the channel this server bridges."""
        return InprocBus(f"local:{self.channel}")

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._listener, self._wake_r], [], [])
            if self._listener not in ready:
                continue
            try:
                sock, address = self._listener.accept()
            except OSError:
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(self, sock, address)
            client.reply("hi")
            threading.Thread(target=client.writer, name="hil-localbus-tx", daemon=True).start()
            threading.Thread(target=client.reader, name="hil-localbus-rx", daemon=True).start()

    def _join(self, client: _Client) -> None:
        with self._lock:
            if not client.closed:
                self.members = (*self.members, client)

    def _drop(self, client: _Client) -> None:
        with self._lock:
            if client in self.members:
                self.members = tuple(m for m in self.members if m is not client)
        try:
            client.sock.close()
        except OSError:
            pass

    def _from_devices(self, msg: can.Message) -> None:
        """A device frame to every client; with none joined, not even formatted (``hil up``
        serves every frame of the cell in real time, mostly to no one)."""
        members = self.members
        if not members:
            return
        element = frame_element(msg)
        for member in members:
            member.push(element)

    def _data_from_devices(self, can_id: int, data: bytes) -> bool:
        """A device's classic data frame (``InprocBus.send_frame``): the element of
        :func:`frame_element` formatted from the ID and data, stamped now as the bus
        stamps a message, with no ``can.Message`` built (none at all with no client)."""
        members = self.members
        if members:
            element = f"< frame {can_id:03X} {time.time():.6f} {data.hex().upper()} >".encode()
            for member in members:
                member.push(element)
        return True

    def from_client(self, sender: _Client, msg: can.Message) -> None:
        """A client's frame: to the devices (synchronously) and every other client."""
        msg.timestamp = time.time()
        others = [member for member in self.members if member is not sender]
        if others:
            element = frame_element(msg)
            for member in others:
                member.push(element)
        account = self.account
        if account is None:
            self.bus.send(msg)
            return
        account.frame_arrived(sender.read_us, sender.queued_bytes)
        try:
            self.bus.send(msg)
        finally:
            account.frame_handled()

    def close(self) -> None:
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        self._thread.join(timeout=2)
        self._listener.close()
        self._wake_r.close()
        self._wake_w.close()
        with self._lock:
            members, self.members = list(self.members), ()
        for member in members:
            with member.ready:
                member.close_locked()
            try:
                member.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self.bus.shutdown()


# --- client (python-can interface "hil_local") -------------------------------------------
class LocalBus(can.BusABC):
    """A member of a local bus served by ``hil up`` (or any socketcand server in raw mode)."""

    def __init__(
        self,
        channel: str = "cell",
        host: str = LOOPBACK,
        port: int = DEFAULT_PORT,
        connect_timeout: float = 2.0,
        **kwargs,
    ):
        self.channel = str(channel)
        self.channel_info = f"hil local bus {self.channel!r} on {host}:{port}"
        try:
            self._sock = socket.create_connection((host, int(port)), timeout=connect_timeout)
        except OSError as err:
            raise LocalBusError(
                f"local:{self.channel}: no daemon at {host}:{port} ({err.strerror or err}); "
                f"start one with `hil up --bus local:{self.channel}`"
            ) from err
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._elements = ElementReader()
        self._pending: collections.deque[str] = collections.deque()
        try:
            self._expect("hi")
            self._sock.sendall(f"< open {self.channel} >".encode())
            self._expect("ok")
            self._sock.sendall(b"< rawmode >")
            self._expect("ok")
        except (OSError, LocalBusError) as err:
            self._sock.close()
            raise LocalBusError(
                f"local:{self.channel}: handshake with {host}:{port} failed: {err}"
            ) from err
        self._sock.settimeout(None)
        self._send_lock = threading.Lock()
        super().__init__(channel=self.channel, **kwargs)

    def _next_element(self, timeout: float | None) -> str | None:
        while not self._pending:
            if timeout is not None:
                ready, _, _ = select.select([self._sock], [], [], timeout)
                if not ready:
                    return None
            chunk = self._sock.recv(65536)
            if not chunk:
                raise can.CanOperationError(f"{self.channel_info}: the daemon closed the bus")
            self._pending.extend(self._elements.feed(chunk))
        return self._pending.popleft()

    def _expect(self, word: str) -> None:
        element = self._next_element(timeout=5.0)
        if element is None:
            raise LocalBusError(f"no answer (expected < {word} >)")
        if element != word:
            raise LocalBusError(element)

    def _recv_internal(self, timeout):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            element = self._next_element(left)
            if element is None:
                return None, False
            words = element.split()
            if words and words[0] == "frame":
                try:
                    msg = parse_frame(words[1:])
                except ValueError:
                    log.warning("%s: malformed frame element %r", self.channel_info, element)
                    continue
                msg.channel = self.channel
                return msg, False
            if words and words[0] == "error":
                log.warning("%s: %s", self.channel_info, element)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._send_lock:
            try:
                self._sock.sendall(send_element(msg))
            except OSError as err:
                raise can.CanOperationError(f"{self.channel_info}: {err}") from err

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._sock.close()
        except OSError:
            pass
