"""SRDOs of a virtual CANopen Safety device (EN 50325-5 / CiA 304) on its live dictionary.

One engine per device reads the SRDO objects (0x1301+, 0x1381+, 0x13FE,
0x13FF; layout in ``hil.protocols.srdo``) from the :class:`ObjectStore`, so an
SDO write is the configuration. What it does:

- **Commissioning.** A device kind passes its SRDO setups (and any other
  values its safety configuration needs, e.g. the heartbeat consumer entry of
  the PLC); they are written over the EDS defaults after every reset, with the
  matching signatures and 0x13FE = 0xA5 -- the configuration a real device
  restores from non-volatile memory. SRDO 1's node-relative COB-IDs come in
  this way (an EDS cannot express 2 x node-ID).
- **Configuration rules** (SDO): SRDO parameters, mapping and signatures are
  written only in pre-operational (0x08000022 otherwise); transmission type
  only 254, COB-ID 1 odd and COB-ID 2 even within 0x101..0x180 (0 = not set),
  0x13FE only 0
  or 0xA5 (0x06090030); mapping entries only while the count is 0, each one an
  existing mappable object of the stated length (0x06040041), the count even
  with each normal/inverted pair the same length and at most 64 bits per frame
  (0x06040042). Any write to 0x1301+/0x1381+ clears 0x13FE.
- **Start check.** NMT start is refused while a used SRDO (direction 1 or 2)
  has a signature that does not match its parameters, COB-ID 2 is not COB-ID
  1 + 1, or 0x13FE is not 0xA5: the node stays pre-operational and sends EMCY
  0x6300 (info byte 0 = SRDO number, 0 for 0x13FE). A node with no SRDO in use
  is not a safety node and starts normally.
- **Operation** (only in NMT operational). Producers send the normal frame
  and its inverted copy back to back on their refresh grid, and at once when
  the device asks (a changed command: event-driven, type 254). Consumers run
  ``SrdoConsumerMonitor`` (SCT, SRVT, exact inverse, length, order, GFC); a
  valid pair is written into the mapped objects (normal and inverted) and
  reported to the device; a fault latches the consumer's safe state, sends
  EMCY 0xFF40..0xFF45 (info byte 0 = SRDO number) and tells the device. The
  safe state lasts until the node leaves and re-enters operational, which
  starts every SRDO afresh (as CANopenNode re-initialises SRDOs on NMT
  changes). The GFC (0x001, no data) puts every consumer in its safe state.
- **Producer guard.** A device may set ``producer_guard``: asked at every
  poll (the device's timer path, whatever its application did), a False
  answer stops every produced SRDO, refresh and ``send_now`` alike, until it
  answers True again; consumers go on. The safety PLC's scan watchdog is one.

Deadlines are checked at every device step; in stepped time that is once per
SYNC, so an SCT expiry is seen at the first SYNC after the deadline.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Callable

from hil.protocols import cia301 as c
from hil.protocols import srdo as s
from hil.protocols.cia301 import ErrorRegisterBit, SdoAbort, SdoAbortError

MAX_FRAME_BITS = 64


@dataclass(frozen=True)
class SrdoSetup:
    """The commissioned configuration of one SRDO."""

    number: int
    direction: int
    cycle_time_ms: int
    srvt_ms: int
    cob_ids: tuple[int, int]
    mapping: tuple[int, ...]

    def comm_params(self) -> dict:
        return {
            "direction": self.direction,
            "cycle_time_ms": self.cycle_time_ms,
            "srvt_ms": self.srvt_ms,
            "transmission_type": s.TRANSMISSION_TYPE,
            "cob_id_1": self.cob_ids[0],
            "cob_id_2": self.cob_ids[1],
        }


@dataclass
class _Channel:
    number: int
    direction: int
    cob_ids: tuple[int, int]
    normal_keys: tuple
    inverted_keys: tuple
    normal_codec: struct.Struct
    inverted_codec: struct.Struct
    monitor: s.SrdoConsumerMonitor | None = None
    schedule: s.SrdoProducerSchedule | None = None
    handlers: list = field(default_factory=list)


class SrdoEngine:
    """All SRDOs of one device, driven by the device's steps, frames and NMT changes."""

    def __init__(self, device):
        self.device = device
        self.store = device.store
        self.count = self.store.get(s.SIGNATURE_INDEX, 0)
        self.setups: list[SrdoSetup] = []
        self.extra_values: dict[tuple[int, int], int] = {}
        self.channels: dict[int, _Channel] = {}
        self._gfc_handler = None
        self._own_gfcs = 0  # GFCs this node sent: the local loopback hands them back
        self.producer_guard: Callable[[int], bool] | None = None
        self._producing = True
        self._install_rules()

    # --- commissioning ------------------------------------------------------------------
    def commission(self, setups: list[SrdoSetup], extra_values: dict | None = None) -> None:
        """The device's stored safety configuration; written now and after every reset."""
        self.setups = list(setups)
        self.extra_values = dict(extra_values or {})
        self.apply_commissioning()

    def apply_commissioning(self) -> None:
        store = self.store
        for setup in self.setups:
            comm, mapi = s.comm_param_index(setup.number), s.mapping_index(setup.number)
            params = setup.comm_params()
            for name, sub in s.COMM_PARAM_SUBS.items():
                store.set(comm, sub, params[name])
            for sub in range(1, self._map_slots(setup.number) + 1):
                store.set(mapi, sub, setup.mapping[sub - 1] if sub <= len(setup.mapping) else 0)
            store.set(mapi, 0, len(setup.mapping))
            store.set(s.SIGNATURE_INDEX, setup.number, self.signature(setup.number))
        for (index, sub), value in self.extra_values.items():
            store.set(index, sub, value)
        if self.setups:
            store.set(s.CONFIG_VALID_INDEX, 0, s.CONFIG_VALID)

    # --- configuration --------------------------------------------------------------------
    def _map_slots(self, n: int) -> int:
        mapi = s.mapping_index(n)
        return max(sub for (index, sub) in self.store.entries if index == mapi)

    def direction(self, n: int) -> int:
        return self.store.get(s.comm_param_index(n), 1)

    def mapping(self, n: int) -> list[int]:
        mapi = s.mapping_index(n)
        return [self.store.get(mapi, i) for i in range(1, self.store.get(mapi, 0) + 1)]

    def signature(self, n: int) -> int:
        comm = s.comm_param_index(n)
        params = {sub: self.store.get(comm, sub) for sub in range(1, 7)}
        return s.srdo_signature(params, self.mapping(n))

    def configuration_error(self) -> int | None:
        """None if the node may start; else the failing SRDO number (0: 0x13FE not valid)."""
        used = [n for n in range(1, self.count + 1) if self.direction(n) != s.DIRECTION_INVALID]
        if not used:
            return None
        if self.store.get(s.CONFIG_VALID_INDEX, 0) != s.CONFIG_VALID:
            return 0
        for n in used:
            comm = s.comm_param_index(n)
            cob1, cob2 = self.store.get(comm, 5), self.store.get(comm, 6)
            if cob2 != cob1 + 1 or not self.mapping(n):
                return n
            if self.store.get(s.SIGNATURE_INDEX, n) != self.signature(n):
                return n
        return None

    def _entry_bits(self, word: int) -> int:
        index, sub, bits = word >> 16, (word >> 8) & 0xFF, word & 0xFF
        entry = self.store.lookup(index, sub)
        if not entry.pdo_mappable or self.store.size_bits(index, sub) != bits:
            raise SdoAbortError(SdoAbort.OBJECT_CANNOT_BE_MAPPED, f"0x{index:04X}:{sub}")
        return bits

    def _install_rules(self) -> None:
        store = self.store

        def pre_operational_only(value=None) -> None:
            if self.device.nmt_state == c.NmtState.OPERATIONAL:
                raise SdoAbortError(
                    SdoAbort.CANNOT_STORE_DEVICE_STATE, "SRDO configuration only in pre-operational"
                )

        def invalidate(value=None) -> None:
            store.set(s.CONFIG_VALID_INDEX, 0, 0)

        def transmission_type(value: int) -> None:
            pre_operational_only()
            if value != s.TRANSMISSION_TYPE:
                raise SdoAbortError(
                    SdoAbort.INVALID_VALUE, f"SRDO transmission type {value}: only 254"
                )

        def cob_id(inverted: bool):
            def check(value: int) -> None:
                pre_operational_only()
                if value and (
                    not s.COB_ID_MIN <= value <= s.COB_ID_MAX or value % 2 == int(inverted)
                ):
                    kind = "even" if inverted else "odd"
                    raise SdoAbortError(
                        SdoAbort.INVALID_VALUE,
                        f"COB-ID 0x{value:X}: an {kind} CAN-ID in 0x101..0x180",
                    )

            return check

        def mapping_count(n: int):
            def check(value: int) -> None:
                pre_operational_only()
                if value % 2:
                    raise SdoAbortError(
                        SdoAbort.PDO_LENGTH_EXCEEDED,
                        "SRDO mapping needs normal/inverted pairs (even count)",
                    )
                mapi = s.mapping_index(n)
                words = [store.get(mapi, i) for i in range(1, value + 1)]
                bits = [self._entry_bits(w) for w in words]
                if any(bits[i] != bits[i + 1] for i in range(0, len(bits), 2)):
                    raise SdoAbortError(
                        SdoAbort.PDO_LENGTH_EXCEEDED, "normal and inverted entry differ in length"
                    )
                if sum(bits[0::2]) > MAX_FRAME_BITS:
                    raise SdoAbortError(
                        SdoAbort.PDO_LENGTH_EXCEEDED, f"{sum(bits[0::2])} bits per frame > 64"
                    )

            return check

        def mapping_entry(n: int):
            def check(value: int) -> None:
                pre_operational_only()
                if store.get(s.mapping_index(n), 0) != 0:
                    raise SdoAbortError(
                        SdoAbort.CANNOT_STORE_DEVICE_STATE,
                        "set the number of mapped objects to 0 first",
                    )
                if value:
                    self._entry_bits(value)

            return check

        def config_valid(value: int) -> None:
            if value not in (0, s.CONFIG_VALID):
                raise SdoAbortError(
                    SdoAbort.INVALID_VALUE, f"configuration valid {value:#x}: 0 or 0xA5"
                )

        for n in range(1, self.count + 1):
            comm, mapi = s.comm_param_index(n), s.mapping_index(n)
            for sub in (1, 2, 3):
                store.validate(comm, sub, pre_operational_only)
            store.validate(comm, 4, transmission_type)
            store.validate(comm, 5, cob_id(False))
            store.validate(comm, 6, cob_id(True))
            store.validate(mapi, 0, mapping_count(n))
            for sub in range(1, self._map_slots(n) + 1):
                store.validate(mapi, sub, mapping_entry(n))
            for index, last in ((comm, 6), (mapi, self._map_slots(n))):
                for sub in range(0 if index == mapi else 1, last + 1):
                    store.on_write(index, sub, invalidate)
            store.validate(s.SIGNATURE_INDEX, n, pre_operational_only)
        store.validate(s.CONFIG_VALID_INDEX, 0, config_valid)

    # --- operation -------------------------------------------------------------------------
    def start(self, now_us: int) -> None:
        """Entering operational: build every used SRDO afresh and send the due pairs."""
        self.stop()
        port = self.device.port
        for n in range(1, self.count + 1):
            direction = self.direction(n)
            if direction == s.DIRECTION_INVALID:
                continue
            comm = s.comm_param_index(n)
            words = self.mapping(n)
            keys = [(w >> 16, (w >> 8) & 0xFF) for w in words]
            normal, inverted = tuple(keys[0::2]), tuple(keys[1::2])

            def codec(ks):
                return struct.Struct("<" + "".join(self.store.structs[k].format[1:] for k in ks))

            channel = _Channel(
                n,
                direction,
                (self.store.get(comm, 5), self.store.get(comm, 6)),
                normal,
                inverted,
                codec(normal),
                codec(inverted),
            )
            cycle_us = self.store.get(comm, 2) * 1000
            if direction == s.DIRECTION_TX:
                channel.schedule = s.SrdoProducerSchedule(cycle_us, now_us)
            else:
                channel.monitor = s.SrdoConsumerMonitor(
                    cycle_us, self.store.get(comm, 3) * 1000, channel.normal_codec.size, now_us
                )
                for is_normal, cob in zip((True, False), channel.cob_ids):
                    handler = self._frame_handler(channel, is_normal)
                    channel.handlers.append((cob, handler))
                    if port is not None:
                        port.subscribe(cob, handler)
            self.channels[n] = channel
        if port is not None and any(ch.monitor for ch in self.channels.values()):
            self._gfc_handler = self._on_gfc
            port.subscribe(s.GFC_ID, self._gfc_handler)
        self.poll(now_us)

    def stop(self) -> None:
        """Leaving operational: no SRDO moves; consumers forget their state."""
        port = self.device.port
        for channel in self.channels.values():
            for cob, handler in channel.handlers:
                if port is not None:
                    port.unsubscribe(cob, handler)
        if self._gfc_handler is not None and port is not None:
            port.unsubscribe(s.GFC_ID, self._gfc_handler)
        self._gfc_handler = None
        self.channels = {}

    def poll(self, now_us: int) -> None:
        """Consumer deadlines and producer refresh, at a device step."""
        if self.producer_guard is not None:
            self._producing = self.producer_guard(now_us)
        for channel in self.channels.values():
            if channel.monitor is not None:
                was_safe = channel.monitor.safe_state
                channel.monitor.poll(now_us)
                if channel.monitor.safe_state and not was_safe:
                    self._entered_safe_state(channel)
            elif self._producing and channel.schedule.due(now_us):
                self._send_pair(channel, now_us)

    def send_now(self, n: int) -> None:
        """Send SRDO n's pair at once (its data changed); the refresh grid goes on."""
        channel = self.channels.get(n)
        if self._producing and channel is not None and channel.schedule is not None:
            self._send_pair(channel, self.device.clock.now_us)

    def send_gfc(self) -> None:
        """Global fail-safe command: every consumer on the bus to its safe state."""
        if self.device.nmt_state == c.NmtState.OPERATIONAL:
            if self._gfc_handler is not None:
                self._own_gfcs += 1
            self.device.port.send(s.GFC_ID, b"")

    def consumer_state(self, n: int) -> int:
        """0 off, 1 waiting for the first pair, 2 valid, 3 safe state."""
        channel = self.channels.get(n)
        if channel is None or channel.monitor is None:
            return 0
        monitor = channel.monitor
        if monitor.safe_state:
            return 3
        return 2 if monitor.data is not None else 1

    def consumer(self, n: int) -> s.SrdoConsumerMonitor | None:
        channel = self.channels.get(n)
        return None if channel is None else channel.monitor

    def _send_pair(self, channel: _Channel, now_us: int) -> None:
        values = self.store.values
        normal = channel.normal_codec.pack(*(values[k] for k in channel.normal_keys))
        _, inverted = s.encode_pair(normal)
        for key, value in zip(channel.inverted_keys, channel.inverted_codec.unpack(inverted)):
            values[key] = value
        port = self.device.port
        port.send(channel.cob_ids[0], normal)
        port.send(channel.cob_ids[1], inverted)
        channel.schedule.sent(now_us)

    def _frame_handler(self, channel: _Channel, is_normal: bool):
        def handle(can_id: int, data: bytes) -> None:
            monitor = channel.monitor
            if monitor is None or self.channels.get(channel.number) is not channel:
                return
            was_safe, pairs = monitor.safe_state, monitor.valid_pairs
            monitor.on_frame(self.device.clock.now_us, is_normal, data)
            if monitor.safe_state and not was_safe:
                self._entered_safe_state(channel)
            elif monitor.valid_pairs != pairs:
                self._store_pair(channel, monitor.data, data)
                self.device.on_srdo_data(channel.number)

        return handle

    def _store_pair(self, channel: _Channel, normal: bytes, inverted: bytes) -> None:
        values = self.store.values
        for keys, codec, data in (
            (channel.normal_keys, channel.normal_codec, normal),
            (channel.inverted_keys, channel.inverted_codec, inverted),
        ):
            for key, value in zip(keys, codec.unpack(data)):
                values[key] = value

    def _on_gfc(self, can_id: int, data: bytes) -> None:
        if not s.is_gfc(can_id, data):
            return
        if self._own_gfcs:  # a CAN controller does not receive its own frame
            self._own_gfcs -= 1
            return
        now = self.device.clock.now_us
        for channel in list(self.channels.values()):
            if channel.monitor is not None and not channel.monitor.safe_state:
                channel.monitor.on_gfc(now)
                self._entered_safe_state(channel)

    def _entered_safe_state(self, channel: _Channel) -> None:
        reason = channel.monitor.reason
        self.device.emcy(
            s.SAFE_STATE_EMCY[reason], ErrorRegisterBit.COMMUNICATION, bytes((channel.number,))
        )
        self.device.on_srdo_safe_state(channel.number, reason)
