"""PDOs linked to the live object dictionary (CiA 301 §7.2.2, §7.5.2.35-.38).

Each PDO channel reads its communication (0x1400+/0x1800+) and mapping
(0x1600+/0x1A00+) parameters from the :class:`ObjectStore`, so a remap by SDO
is the configuration, and compiles them into one ``struct`` for the per-cycle
path. The CiA 301 remap procedure is enforced by validators:

- COB-ID (sub 1): the CAN-ID may change only while the PDO is invalid (bit 31
  set); an extended (bit 29) or restricted CAN-ID is refused with 0x06090030;
- transmission type (sub 2): TPDO 0-240, 254, 255 (RTR types 252/253 are not
  supported); RPDO 0-240, 254, 255; anything else 0x06090030;
- inhibit time and SYNC start value: only while the PDO is invalid;
- mapping entries: only while the PDO is invalid and the count (sub 0) is 0;
  an entry must name an existing (0x06020000 / 0x06090011), mappable object
  of matching length whose access suits the direction (0x06040041); the count
  may be set only if the mapped entries fit in 64 bits (0x06040042).

A write that the PDO's present state forbids is answered with 0x08000022.

Transmission: TPDO type 0 is sent on SYNC when its data changed since the
last transmission; types 1-240 on every n-th SYNC; 254/255 when their data
changes (checked after every device step, no faster than the inhibit time)
and when the event timer expires. An RPDO's event timer is its deadline:
after its first reception, a longer gap sends EMCY 0x8250 (RPDO timeout,
manufacturer byte 0 = RPDO number), once per gap; when every RPDO is
back, the error is reset (EMCY 0x0000 once no error is left). Synchronous RPDO data (types 0-240)
takes
effect at the next SYNC; event RPDOs (254/255) at once. A PDO with 0 mapped
objects is not active (neither sent nor processed). A received value
outside its object's EDS limits (or refused by the device's validator) is not
applied, as an SDO write of it would be refused; the other objects of that
RPDO are. PDOs only move in NMT operational.
"""

from __future__ import annotations

import struct
from operator import itemgetter
from typing import Callable

from devices.canopen.objects import ObjectStore
from hil.protocols import cia301 as c
from hil.protocols.cia301 import SdoAbort, SdoAbortError

MAX_PDO_BITS = 64


def _restricted(can_id: int) -> bool:
    """CiA 301 §7.3.5 restricted CAN-IDs, which a PDO may not use."""
    return (
        can_id <= 0x7F
        or 0x101 <= can_id <= 0x180
        or 0x581 <= can_id <= 0x5FF
        or 0x601 <= can_id <= 0x67F
        or 0x6E0 <= can_id <= 0x6FF
        or can_id >= 0x701
    )


class PdoChannel:
    """One RPDO or TPDO and its compiled layout."""

    def __init__(self, store: ObjectStore, number: int, transmit: bool):
        self.store = store
        self.transmit = transmit
        self.number = number
        self.comm_index = (0x1800 if transmit else 0x1400) + number
        self.map_index = (0x1A00 if transmit else 0x1600) + number
        self.keys: tuple[tuple[int, int], ...] = ()
        self.codec = struct.Struct("<")
        self._getter: Callable = lambda values: ()
        self._reset_timing()
        self.compile()

    # --- configuration --------------------------------------------------------
    @property
    def cob_word(self) -> int:
        return self.store.get(self.comm_index, 1)

    @property
    def valid(self) -> bool:
        return not self.cob_word & c.COB_ID_INVALID

    @property
    def active(self) -> bool:
        """Valid and with mapped objects (CiA 301: 0 mapped objects = PDO not active)."""
        return self.valid and bool(self.keys)

    @property
    def can_id(self) -> int:
        return self.cob_word & 0x7FF

    @property
    def transmission_type(self) -> int:
        return self.store.get(self.comm_index, 2)

    @property
    def inhibit_us(self) -> int:
        return self.store.get(self.comm_index, 3) * 100 if self.transmit else 0

    @property
    def event_timer_us(self) -> int:
        return self.store.get(self.comm_index, 5) * 1000

    def mapped(self) -> list[tuple[int, int, int]]:
        count = self.store.get(self.map_index, 0)
        words = [self.store.get(self.map_index, i) for i in range(1, count + 1)]
        return [(w >> 16, (w >> 8) & 0xFF, w & 0xFF) for w in words]

    def compile(self) -> None:
        """Build the struct and value getter of the current mapping."""
        mapping = self.mapped()
        # the dictionary's own key objects: a lookup by identity, no tuple compare per frame
        self.keys = tuple(self.store.key(index, sub) for index, sub, _ in mapping)
        codes = "".join(self.store.structs[key].format[1:] for key in self.keys)
        self.codec = struct.Struct("<" + codes)
        if len(self.keys) == 1:
            key = self.keys[0]
            self._getter = lambda values: (values[key],)
        elif self.keys:
            self._getter = itemgetter(*self.keys)
        else:
            self._getter = lambda values: ()
        entries = self.store.entries
        #: per mapped object: its key and EDS limits (RPDO data is checked against them)
        self._targets = tuple((key, entries[key].min, entries[key].max) for key in self.keys)
        self.last_sent = None

    def install_validators(self) -> None:
        store, comm, mapi = self.store, self.comm_index, self.map_index

        def must_be_invalid() -> None:
            if self.valid:
                raise SdoAbortError(SdoAbort.CANNOT_STORE_DEVICE_STATE, "PDO is valid")

        def check_cob(value: int) -> None:
            if value & c.COB_ID_EXTENDED:
                raise SdoAbortError(SdoAbort.INVALID_VALUE, "29-bit CAN-IDs not supported")
            new_id = value & 0x7FF
            if self.valid and new_id != self.can_id:
                raise SdoAbortError(
                    SdoAbort.CANNOT_STORE_DEVICE_STATE, "set bit 31 before changing the CAN-ID"
                )
            if not value & c.COB_ID_INVALID and _restricted(new_id):
                raise SdoAbortError(SdoAbort.INVALID_VALUE, f"restricted CAN-ID 0x{new_id:03X}")

        def check_type(value: int) -> None:
            if not (value <= 240 or value in (254, 255)):
                raise SdoAbortError(SdoAbort.INVALID_VALUE, f"transmission type {value}")

        def check_count(value: int) -> None:
            must_be_invalid()
            words = [store.get(mapi, i) for i in range(1, value + 1)]
            bits = 0
            for word in words:
                self._check_entry(word)
                bits += word & 0xFF
            if bits > MAX_PDO_BITS:
                raise SdoAbortError(SdoAbort.PDO_LENGTH_EXCEEDED, f"{bits} bits")

        def check_entry(value: int) -> None:
            must_be_invalid()
            if store.get(mapi, 0) != 0:
                raise SdoAbortError(
                    SdoAbort.CANNOT_STORE_DEVICE_STATE,
                    "set the number of mapped objects to 0 first",
                )
            if value:
                self._check_entry(value)

        store.validate(comm, 1, check_cob)
        store.validate(comm, 2, check_type)
        if self.transmit:
            store.validate(comm, 3, lambda v: must_be_invalid())
            store.validate(comm, 6, lambda v: must_be_invalid())
        store.validate(mapi, 0, check_count)
        for sub in range(1, 9):
            store.validate(mapi, sub, check_entry)
        store.on_write(mapi, 0, lambda v: self.compile())
        store.on_write(comm, 1, lambda v: self._reset_timing())

    def _check_entry(self, word: int) -> None:
        index, sub, bits = word >> 16, (word >> 8) & 0xFF, word & 0xFF
        entry = self.store.lookup(index, sub)
        size = self.store.size_bits(index, sub)
        if not entry.pdo_mappable or size != bits:
            raise SdoAbortError(SdoAbort.OBJECT_CANNOT_BE_MAPPED, f"0x{index:04X}:{sub}")
        if self.transmit and entry.access_type == "wo":
            raise SdoAbortError(SdoAbort.OBJECT_CANNOT_BE_MAPPED, "write-only in a TPDO")
        if not self.transmit and entry.access_type in ("ro", "const"):
            raise SdoAbortError(SdoAbort.OBJECT_CANNOT_BE_MAPPED, "read-only in an RPDO")

    def _reset_timing(self) -> None:
        self.last_sent: bytes | None = None
        self.last_sent_us: int | None = None
        self.sync_count = 0
        self.pending: bytes | None = None  # synchronous RPDO data awaiting SYNC
        self.last_received_us: int | None = None  # RPDO deadline monitoring
        self.deadline_missed = False

    # --- data -----------------------------------------------------------------
    def pack(self) -> bytes:
        return self.codec.pack(*self._getter(self.store.values))

    def apply(self, data: bytes) -> None:
        """Write received RPDO data into the dictionary, object by object: the EDS limits
        (which hold for PDOs too), the device's validator, the value, its write hooks;
        ``ObjectStore.check_range`` and ``write_value`` written out (the per-frame path).
        A value refused (``SdoAbortError``) is not applied, as an SDO write of it would be
        refused; the other objects are."""
        store = self.store
        values, validators, hooks = store.values, store.validators, store.write_hooks
        for (key, low, high), value in zip(self._targets, self.codec.unpack_from(data)):
            if (low is not None and value < low) or (high is not None and value > high):
                continue
            try:
                validator = validators.get(key)
                if validator is not None:
                    validator(value)
                values[key] = value
                for hook in hooks.get(key, ()):
                    hook(value)
            except SdoAbortError:
                pass


class PdoEngine:
    """All PDO channels of one device, driven by SYNC, device steps and RPDO frames."""

    def __init__(
        self,
        store: ObjectStore,
        n_rpdo: int,
        n_tpdo: int,
        send: Callable[[int, bytes], None],
        emcy: Callable[..., None],
        now_us: Callable[[], int] = lambda: 0,
        error_gone: Callable[[int], None] = lambda code: None,
    ):
        self.store = store
        self.rpdos = [PdoChannel(store, n, False) for n in range(n_rpdo)]
        self.tpdos = [PdoChannel(store, n, True) for n in range(n_tpdo)]
        #: where frames go (the device's port once attached, see ``CanopenDevice.attach``)
        self.send = send
        self._emcy = emcy
        #: the node is in NMT operational (the node sets it on every state change): PDOs
        #: move only then
        self.operational = False
        #: synchronous RPDO data awaits the next SYNC (``on_sync`` has work)
        self.latched = False
        #: event TPDOs or RPDO deadlines to watch, or a configuration not compiled yet
        #: (``poll_events`` has work; the node skips the call otherwise)
        self.polls = True
        self._now_us = now_us
        self._error_gone = error_gone
        for channel in self.rpdos + self.tpdos:
            channel.install_validators()
        # TPDOs by trigger, rebuilt only after a configuration write (per-cycle path)
        self._sync_tpdos: list[PdoChannel] = []
        self._event_tpdos: list[PdoChannel] = []
        #: (channel, CAN-ID, transmission type, its struct's pack, its value getter)
        self._sync_plan: list[tuple[PdoChannel, int, int, Callable, Callable]] = []
        self._event_plan: list[tuple[PdoChannel, int, int, int]] = []
        self._rpdo_modes: list[tuple[bool, bool]] = []
        self._rpdo_deadlines: list[tuple[PdoChannel, int]] = []
        self._stale = True
        for channel in self.tpdos + self.rpdos:
            for sub in (1, 2, 3, 5, 6) if channel.transmit else (1, 2, 5):
                store.on_write(channel.comm_index, sub, self._configuration_changed)
            store.on_write(channel.map_index, 0, self._configuration_changed)

    def _configuration_changed(self, value=None) -> None:
        self._stale = True
        self.polls = True  # poll_events compiles the plan and says again

    def _sort_tpdos(self) -> None:
        """Compile the per-cycle plan: each active TPDO with its CAN-ID, transmission type,
        inhibit time and event timer read once (every write to them marks the plan stale)."""
        active = [ch for ch in self.tpdos if ch.active]
        self._sync_tpdos = [ch for ch in active if ch.transmission_type <= 240]
        self._event_tpdos = [ch for ch in active if ch.transmission_type >= 254]
        self._sync_plan = [
            (ch, ch.can_id, ch.transmission_type, ch.codec.pack, ch._getter)
            for ch in self._sync_tpdos
        ]
        # RPDOs: (active, synchronous) by number, and the deadlines to watch
        self._rpdo_modes = [(ch.active, ch.transmission_type <= 240) for ch in self.rpdos]
        self._rpdo_deadlines = [
            (ch, ch.event_timer_us) for ch in self.rpdos if ch.active and ch.event_timer_us
        ]
        self._event_plan = [
            (ch, ch.can_id, ch.inhibit_us, ch.event_timer_us) for ch in self._event_tpdos
        ]
        self.polls = bool(self._event_plan or self._rpdo_deadlines)
        self._stale = False

    def reset(self) -> None:
        for channel in self.rpdos + self.tpdos:
            channel.compile()
            channel._reset_timing()
        self.latched = False
        self._configuration_changed()

    def discard_latched(self) -> None:
        """Leaving operational: synchronous RPDO data not yet latched never acts."""
        for channel in self.rpdos:
            channel.pending = None
        self.latched = False

    def on_rpdo(self, channel: PdoChannel, data: bytes) -> None:
        if self._stale:
            self._sort_tpdos()
        active, synchronous = self._rpdo_modes[channel.number]
        if not (active and self.operational):
            return
        if len(data) < channel.codec.size:
            self._emcy(c.EmcyCode.PDO_LENGTH_ERROR)
            return
        channel.last_received_us = self._now_us()
        if channel.deadline_missed:
            channel.deadline_missed = False
            if not any(ch.deadline_missed for ch in self.rpdos):
                self._error_gone(c.EmcyCode.RPDO_TIMEOUT)
        if synchronous:
            channel.pending = bytes(data)
            self.latched = True
        else:
            channel.apply(data)

    def on_sync(self, now_us: int) -> None:
        """Latch synchronous RPDOs (in RPDO order). Call before the device samples; the
        node calls it only while ``latched`` (still set if taking effect raised: the
        data not yet applied acts at the next SYNC)."""
        if self.operational:
            for channel in self.rpdos:
                if channel.pending is not None:
                    data, channel.pending = channel.pending, None
                    channel.apply(data)
        self.latched = False

    def send_sync_tpdos(self, now_us: int) -> None:
        """Send the synchronous TPDOs due at this SYNC. Call after the device sampled."""
        if not self.operational:
            return
        if self._stale:
            self._sort_tpdos()
        send = self.send
        values = self.store.values
        for channel, can_id, ttype, pack, getter in self._sync_plan:
            if ttype == 1:  # every SYNC (the common case)
                data = pack(*getter(values))
            elif ttype == 0:
                data = pack(*getter(values))
                if data == channel.last_sent:
                    continue
            else:
                count = channel.sync_count + 1
                if count < ttype:
                    channel.sync_count = count
                    continue
                channel.sync_count = 0
                data = pack(*getter(values))
            channel.last_sent = data
            channel.last_sent_us = now_us
            send(can_id, data)

    def poll_events(self, now_us: int) -> None:
        """Send event-driven TPDOs whose data changed or whose event timer expired;
        watch RPDO deadlines (sub 5 of 0x1400+: from the first reception on, a
        gap longer than the event timer sends EMCY 0x8250 once per gap). The node calls
        it only while ``polls``."""
        if not self.operational:
            return
        if self._stale:
            self._sort_tpdos()
        for channel, timer in self._rpdo_deadlines:
            last_us = channel.last_received_us
            if last_us is None or channel.deadline_missed:
                continue
            if now_us - last_us > timer:
                channel.deadline_missed = True
                self._emcy(
                    c.EmcyCode.RPDO_TIMEOUT,
                    c.ErrorRegisterBit.COMMUNICATION,
                    bytes((channel.number + 1,)),
                )
        if not self.operational:  # the error behaviour (0x1029:1) left operational
            return
        for channel, can_id, inhibit_us, timer in self._event_plan:
            last_us = channel.last_sent_us
            if last_us is not None and now_us - last_us < inhibit_us:
                continue
            data = channel.pack()
            expired = timer and (last_us is None or now_us - last_us >= timer)
            if data != channel.last_sent or expired:
                channel.last_sent = data
                channel.last_sent_us = now_us
                self.send(can_id, data)
