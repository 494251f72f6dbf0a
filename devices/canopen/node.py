"""The CANopen device base: NMT slave, heartbeat, SDO server, PDOs, EMCY (CiA 301).

A device kind subclasses :class:`CanopenDevice`, names its EDS (``kind``) and
implements its profile and physics in three hooks:

- ``firmware_reset()``: application state back to power-on (reset node);
- ``step(now_us)``: advance the firmware and the plant to ``now_us``;
- ``on_sync_latched()``: called at SYNC after synchronous RPDO data took
  effect and before the firmware steps and TPDOs are sampled.

What the base does, per CiA 301:

- boot-up (0x700+ID, one byte 0x00) at power-on and after each reset, then
  pre-operational; NMT start / stop / enter pre-operational / reset node /
  reset communication for its ID and for broadcast 0; other command bytes and
  frames not 2 bytes long are ignored (NMT has no error reply);
- heartbeat producer (0x1017, ms; 0 disables) on the device clock from boot;
- heartbeat consumer (0x1016: node ID in bits 16-23, time in ms in bits 0-15):
  monitoring of a node starts with its first heartbeat; a miss sends EMCY
  0x8130 and calls ``on_heartbeat_lost(node)``; when every lost node beats
  again the error is gone (EMCY 0x0000 if no other error remains, CiA 301
  §7.2.7.1 error-free transition); a second entry with a time
  for an already monitored node is refused with 0x06040043 (CiA 301
  §7.5.2.20), a node ID above 127 or reserved bits 24-31 with 0x06090030;
- SDO server in pre-operational and operational (entering stopped drops an
  open transfer silently); PDOs in operational (leaving it discards
  synchronous RPDO data not yet latched); EMCY
  (COB-ID 0x1014) in pre-operational and operational; like a PDO COB-ID, the
  EMCY COB-ID refuses 29-bit and restricted CAN-IDs (0x06090030) and a CAN-ID
  change while valid (0x08000022);
- reset communication reloads the EDS defaults of 0x1000-0x1FFF, reset node
  those of the whole dictionary;
- an active error is listed once in the active errors however often it is
  reported (memory stays bounded under any frame stream); each report still
  goes to 0x1003 and the bus as before.

Internal software error (a firmware bug: device code raised, see
``devices.base``): the device's error state is what a CANopenNode-based
firmware does. The communication stack and the application are guarded
apart: an exception in the application (the kind's ``step``,
``on_sync_latched``, RPDO data taking effect, TPDO sampling, an SDO request)
costs only the rest of that piece of work; heartbeat, timers, NMT and SDO go
on. The first such error sends EMCY 0x6100 (software internal; error
register bit 0 generic only, as CANopenNode's CO_EM_GENERIC_SOFTWARE_ERROR:
CiA 301 has no class bit for software), records it in 0x1003 and acts on the
NMT state as 0x1029:2 (device internal error) says: 0 pre-operational if
operational (default: no PDO carries data the firmware may not have
computed), 1 no change, 2 stopped. The error stays active (0x1001 bit 0,
further exceptions send no new EMCY) until an NMT reset node or reset
communication clears it; the device keeps answering NMT, heartbeat and SDO
meanwhile, so a host can read 0x1001/0x1003 and reset it. An SDO request
that raised is answered with abort 0x08000000 (general error). 0x1029:1
(communication error: a consumed heartbeat lost, an RPDO deadline missed)
acts the same way, default 1 (no change).
"""

from __future__ import annotations

from devices.base import BusPort, VirtualDevice
from devices.canopen.objects import ObjectStore
from devices.canopen.pdo import PdoChannel, PdoEngine, _restricted
from devices.canopen.sdo_server import SDO_TIMEOUT_US, SdoServer
from devices.canopen.srdo import SrdoEngine
from hil.clock import DeviceClock
from hil.protocols import cia301 as c
from hil.protocols.cia301 import EmcyCode, ErrorRegisterBit, NmtCommand, NmtState, SdoAbort
from hil.protocols.cia301 import SdoAbortError
from hil.protocols.eds import eds_path, load_od
from hil.protocols.srdo import CONFIG_VALID_INDEX, SAFE_STATE_EMCY, SrdoEmcy

COMMUNICATION_AREA = range(0x1000, 0x2000)
OPERATIONAL = NmtState.OPERATIONAL  # a module constant: the per-frame checks skip the enum lookup
ERROR_BEHAVIOUR = 0x1029
COMMUNICATION_ERROR, INTERNAL_ERROR = 1, 2  # sub-indices of 0x1029
TO_PRE_OPERATIONAL, NO_CHANGE, TO_STOPPED = 0, 1, 2  # its values (CiA 301 §7.5.2.32)


class CanopenDevice(VirtualDevice):
    """Base of the virtual CANopen devices."""

    protocol = "CANopen"

    def __init__(self, node_id: int, clock: DeviceClock, serial_number: int | None = None):
        if not 1 <= node_id <= 127:
            raise ValueError(f"CANopen node ID must be 1..127, got {node_id}")
        super().__init__(node_id, clock)
        self.store = ObjectStore(load_od(self.kind, node_id))
        self.serial_number = node_id if serial_number is None else serial_number
        self.nmt_state = NmtState.BOOTUP
        self.sdo = SdoServer(
            self.store,
            self._send_sdo,
            lambda: self.clock.now_us,
            lambda: self.nmt_state != NmtState.STOPPED,
        )
        info = self.store.od.device_information
        self.pdo = PdoEngine(
            self.store,
            info.nr_of_RXPDO or 0,
            info.nr_of_TXPDO or 0,
            self._send,
            self._pdo_emcy,
            lambda: self.clock.now_us,
            lambda code: self._drop_errors(lambda active: active == code),
        )
        self._rpdo_handlers: dict[int, object] = {}
        self._heartbeat_due_us: int | None = None
        self._consumed: dict[int, int] = {}  # node -> last heartbeat time (us)
        #: node -> its consumer heartbeat time (ms) from 0x1016, read again whenever the
        #: subscriptions are (0x1016 writes, resets)
        self._consumer_ms: dict[int, int] = {}
        self._lost: set[int] = set()
        self.errors: list[int] = []  # active errors (EMCY codes), oldest first
        self._error_bits: list[int] = []  # the 0x1001 bits of each active error
        self._install_communication_rules()
        #: CANopen Safety SRDOs (devices whose EDS has 0x13FE), see devices.canopen.srdo
        self.srdo = SrdoEngine(self) if (CONFIG_VALID_INDEX, 0) in self.store.entries else None
        self._load_consumers()

    # --- hooks for device kinds ------------------------------------------------------
    def firmware_reset(self) -> None:
        """Application state back to power-on (NMT reset node)."""

    def step(self, now_us: int) -> None:
        """Advance firmware and plant to ``now_us``."""

    def on_sync_latched(self) -> None:
        """SYNC: synchronous RPDO data took effect; the firmware steps next."""

    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: when ``step`` next has work of its own (see ``next_due_us``);
        default every tick. A kind that answers later or None must make ``step`` over
        the skipped gap exact and cheap (its outputs cannot change meanwhile)."""
        return now_us

    def on_heartbeat_lost(self, node: int) -> None:
        """A consumed heartbeat was missed (after the EMCY was sent)."""

    def on_nmt_change(self, old: NmtState, new: NmtState) -> None:
        """The NMT state changed."""

    def on_srdo_data(self, number: int) -> None:
        """A consumed SRDO delivered a valid pair (now in its mapped objects)."""

    def on_srdo_safe_state(self, number: int, reason: str) -> None:
        """A consumed SRDO entered its safe state (after its EMCY was sent)."""

    # --- device lifecycle ------------------------------------------------------------
    def describe_file(self):
        return eds_path(self.kind)

    def attach(self, port: BusPort) -> None:
        super().attach(port)
        self.pdo.send = port.send  # PDOs straight to the port (the per-frame path)
        port.subscribe(c.NMT_ID, self._on_nmt)
        port.subscribe(c.SDO_RX_BASE + self.node_id, self._on_sdo)
        self._refresh_subscriptions()

    def start(self) -> None:
        self._boot()

    # on_sync and advance_to are ``_application`` calls written out (the per-cycle path):
    # a piece of work that raises faults the device, and the next piece still runs
    def on_sync(self, counter: int | None) -> None:
        now = self.clock.now_us
        pdo = self.pdo
        if pdo.latched:  # synchronous RPDO data to take effect
            try:
                pdo.on_sync(now)
            except Exception as err:  # noqa: BLE001 - the communication stack goes on
                self.fault(err, "SYNC: RPDO data")
        try:
            self.on_sync_latched()
        except Exception as err:  # noqa: BLE001
            self.fault(err, "SYNC")
        self.advance_to(now)
        try:
            pdo.send_sync_tpdos(now)
        except Exception as err:  # noqa: BLE001
            self.fault(err, "SYNC: TPDOs")

    def advance_to(self, now_us: int) -> None:
        try:
            self.step(now_us)
        except Exception as err:  # noqa: BLE001 - the communication stack goes on
            self.fault(err, "firmware step")
        due = self._heartbeat_due_us
        if (due is not None and now_us >= due) or self._consumed or self.sdo.transfer is not None:
            self._run_timers(now_us)  # a timer may be due
        srdo = self.srdo
        if srdo is not None and (srdo.channels or srdo.producer_guard is not None):
            try:  # SRDOs running, or a producer guard to ask (it may trip a watchdog)
                srdo.poll(now_us)
            except Exception as err:  # noqa: BLE001
                self.fault(err, "SRDO")
        pdo = self.pdo
        if pdo.polls and pdo.operational:  # event TPDOs, RPDO deadlines
            try:
                pdo.poll_events(now_us)
            except Exception as err:  # noqa: BLE001
                self.fault(err, "event PDOs")

    def next_due_us(self, now_us: int) -> int | None:
        """The firmware's due time (``firmware_due_us``) and the communication stack's:
        heartbeat production, consumed-heartbeat deadlines, an open SDO transfer's
        timeout; in operational every tick while SRDOs run (or a producer guard is to be
        asked) or event-driven TPDOs run (their data is polled), else the RPDO deadlines.
        An SRDO engine with no channel configured (a drive not commissioned) asks for
        nothing."""
        due = self.firmware_due_us(now_us)
        if due is not None and due <= now_us:
            return now_us
        candidates = [due, self._heartbeat_due_us]
        consumer_ms = self._consumer_ms
        for node, last_us in self._consumed.items():
            limit_us = consumer_ms.get(node, 0) * 1000
            if limit_us and node not in self._lost:
                candidates.append(last_us + limit_us + 1)
        transfer = self.sdo.transfer
        if transfer is not None:
            candidates.append(transfer.last_us + SDO_TIMEOUT_US + 1)
        if self.nmt_state == NmtState.OPERATIONAL:
            pdo = self.pdo
            srdo = self.srdo
            if srdo is not None and (srdo.channels or srdo.producer_guard is not None):
                return now_us  # what advance_to polls: running SRDOs or a guard to ask
            if pdo._stale:
                pdo._sort_tpdos()
            if pdo._event_tpdos:
                return now_us
            for channel in pdo.rpdos:
                last_us = channel.last_received_us
                if (
                    last_us is not None
                    and not channel.deadline_missed
                    and channel.active
                    and channel.event_timer_us
                ):
                    candidates.append(last_us + channel.event_timer_us + 1)
        due = min((t for t in candidates if t is not None), default=None)
        return due

    def _application(self, work, *args, where: str) -> None:
        """Run one piece of work; if it raises, the device's error state, and go on."""
        try:
            work(*args)
        except Exception as err:  # noqa: BLE001 - the communication stack goes on
            self.fault(err, where)

    # --- error state ----------------------------------------------------------------------
    @property
    def internal_error(self) -> bool:
        """An internal software error is active (until reset node or reset communication)."""
        return EmcyCode.SOFTWARE_INTERNAL in self.errors

    def enter_error_state(self, where: str) -> None:
        """Internal software error: EMCY 0x6100 once, then the NMT state 0x1029:2 asks for."""
        if self.internal_error:
            return
        self.emcy(EmcyCode.SOFTWARE_INTERNAL, ErrorRegisterBit.GENERIC)
        self._error_behaviour(INTERNAL_ERROR)
        self.on_internal_error(where)

    def on_internal_error(self, where: str) -> None:
        """Hook: the device kind's own reaction to an internal software error (after the EMCY)."""

    def _pdo_emcy(self, code: int, *args) -> None:
        self.emcy(code, *args)
        if code == EmcyCode.RPDO_TIMEOUT:
            self._error_behaviour(COMMUNICATION_ERROR)

    def _error_behaviour(self, sub: int) -> None:
        """CiA 301 0x1029: pre-operational (only from operational), no change, or stopped."""
        if (ERROR_BEHAVIOUR, sub) not in self.store.entries:
            return
        action = self.store.get(ERROR_BEHAVIOUR, sub)
        if action == TO_PRE_OPERATIONAL and self.nmt_state == NmtState.OPERATIONAL:
            self._set_state(NmtState.PRE_OPERATIONAL)
        elif action == TO_STOPPED and self.nmt_state != NmtState.STOPPED:
            self._set_state(NmtState.STOPPED)

    # --- EMCY ---------------------------------------------------------------------------
    def emcy(self, code: int, register: int = ErrorRegisterBit.GENERIC, info: bytes = b"") -> None:
        """Record an error (0x1001, 0x1003) and send the EMCY frame."""
        value = int(register) | ErrorRegisterBit.GENERIC
        self.store.set(0x1001, 0, self.store.get(0x1001, 0) | value)
        if int(code) in self.errors:  # already active: listed once, its bits merged
            i = self.errors.index(int(code))
            self._error_bits[i] |= value
        else:
            self.errors.append(int(code))
            self._error_bits.append(value)
        self.emcy_event(code, info)

    def emcy_event(self, code: int, info: bytes = b"") -> None:
        """An EMCY that reports an event, not a lasting error: into the history 0x1003
        and onto the bus, but not into the active errors (no EMCY 0x0000 follows)."""
        depth = max(sub for (index, sub) in self.store.entries if index == 0x1003)
        history = [self.store.get(0x1003, i) for i in range(1, depth)]
        self.store.set(
            0x1003, 1, (int.from_bytes(info[:2].ljust(2, b"\0"), "little") << 16) | int(code)
        )
        for i, word in enumerate(history, start=2):
            self.store.set(0x1003, i, word)
        self.store.set(0x1003, 0, min(self.store.get(0x1003, 0) + 1, depth))
        self._send_emcy(int(code), info)

    def emcy_reset(self) -> None:
        """The device kind's errors are gone: clear 0x1001 and send EMCY 0x0000 (error reset).

        Heartbeat errors of nodes that are still lost stay active (0x1001 keeps
        their bits, no EMCY 0x0000 yet); the base clears them when the heartbeat
        returns.
        """
        if not self.errors and not self.store.get(0x1001, 0):
            return
        keep_heartbeat = bool(self._lost)
        self._drop_errors(lambda code: not (keep_heartbeat and code == EmcyCode.HEARTBEAT_ERROR))

    def clear_errors(self, codes) -> None:
        """These errors are gone (if active): EMCY 0x0000 once no error is left."""
        if not self.errors:  # the common case: nothing active (no set built)
            return
        codes = {int(code) for code in codes}
        if any(code in codes for code in self.errors):
            self._drop_errors(lambda code: code in codes)

    def _drop_errors(self, drops) -> None:
        """Forget the active errors ``drops`` selects; EMCY 0x0000 once none is left."""
        kept = [
            (code, bits) for code, bits in zip(self.errors, self._error_bits) if not drops(code)
        ]
        self.errors[:] = [code for code, _ in kept]
        self._error_bits[:] = [bits for _, bits in kept]
        register = 0
        for _, bits in kept:
            register |= bits
        self.store.set(0x1001, 0, register)
        if not kept:
            self._send_emcy(EmcyCode.NO_ERROR, b"")

    def _send_emcy(self, code: int, info: bytes) -> None:
        cob = self.store.get(0x1014, 0)
        if cob & c.COB_ID_INVALID or self.nmt_state not in (
            NmtState.PRE_OPERATIONAL,
            NmtState.OPERATIONAL,
        ):
            return
        self._send(cob & 0x7FF, c.emcy_frame(code, self.store.get(0x1001, 0), info))

    # --- internals ------------------------------------------------------------------------
    def _send(self, can_id: int, data: bytes) -> None:
        self.port.send(can_id, data)

    def _send_sdo(self, data: bytes) -> None:
        self._send(c.SDO_TX_BASE + self.node_id, data)

    def _boot(self) -> None:
        old = self.nmt_state
        self.nmt_state = NmtState.BOOTUP
        self.pdo.operational = False
        self._send(c.HEARTBEAT_BASE + self.node_id, c.heartbeat_frame(NmtState.BOOTUP))
        self._set_state(NmtState.PRE_OPERATIONAL, old)
        self._restart_heartbeat()

    def _set_state(self, new: NmtState, old: NmtState | None = None) -> None:
        old = self.nmt_state if old is None else old
        self.nmt_state = new
        self.pdo.operational = new == OPERATIONAL
        if new != NmtState.OPERATIONAL:
            self.pdo.discard_latched()  # synchronous RPDO data never acts outside operational
        if new == NmtState.STOPPED:
            self.sdo.reset()  # no SDO in stopped: an open transfer ends without a frame
        if self.srdo is not None and new != old:
            if new == NmtState.OPERATIONAL:
                self._clear_srdo_errors()
                self.srdo.start(self.clock.now_us)
            else:
                self.srdo.stop()
        if new != old:
            self.on_nmt_change(old, new)

    def _start_operational(self) -> None:
        """NMT start, unless the SRDO configuration is not valid (EMCY 0x6300, stay)."""
        failing = None if self.srdo is None else self.srdo.configuration_error()
        if failing is not None:
            self.emcy(SrdoEmcy.CONFIGURATION_INVALID, ErrorRegisterBit.GENERIC, bytes((failing,)))
            return
        self.clear_errors((SrdoEmcy.CONFIGURATION_INVALID,))
        self._set_state(NmtState.OPERATIONAL)

    def _clear_srdo_errors(self) -> None:
        """SRDOs start afresh: the safe-state errors of the previous run are gone."""
        self.clear_errors(SAFE_STATE_EMCY.values())

    def _reset(self, whole_dictionary: bool) -> None:
        selects = (
            (lambda index: True)
            if whole_dictionary
            else (lambda index: index in COMMUNICATION_AREA)
        )
        self.store.reset(selects)
        self.store.set(0x1018, 4, self.serial_number)
        self.sdo.reset()
        self.pdo.reset()
        self.errors.clear()
        self._error_bits.clear()
        self._consumed.clear()
        self._lost.clear()
        if self.srdo is not None:
            self.srdo.stop()
            self.srdo.apply_commissioning()
        if whole_dictionary:
            self.firmware_reset()
        self._refresh_subscriptions()
        self._boot()

    def _on_nmt(self, can_id: int, data: bytes) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        command = data[0]
        if command == NmtCommand.START:
            if self.nmt_state != NmtState.OPERATIONAL:
                self._start_operational()
        elif command == NmtCommand.STOP:
            self._set_state(NmtState.STOPPED)
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self._set_state(NmtState.PRE_OPERATIONAL)
        elif command == NmtCommand.RESET_NODE:
            self._reset(whole_dictionary=True)
        elif command == NmtCommand.RESET_COMMUNICATION:
            self._reset(whole_dictionary=False)

    def _on_sdo(self, can_id: int, data: bytes) -> None:
        self.sdo.on_request(data)

    def _restart_heartbeat(self) -> None:
        period_ms = self.store.get(0x1017, 0)
        self._heartbeat_due_us = self.clock.now_us + period_ms * 1000 if period_ms else None

    def heartbeat_tick(self, now_us: int) -> int | None:
        """Real time, a tick at which this node is due and no frame reached it since its last
        advance: when its heartbeat is all it has to do, send it and return the next due
        time (what ``advance_to`` then ``next_due_us`` would do and return); else None,
        and nothing was done (the side advances it as usual).

        "All it has to do": the heartbeat is due; outside operational (no SRDO channel,
        no PDO polled; the PLC's producer guard only clears its scan time there); no
        consumed heartbeat and no SDO transfer; the firmware has nothing due
        (``firmware_due_us`` None: by its contract ``step`` over the gap is exact and its
        outputs cannot change, so the step is left to the next advance). An idle cell's
        real-time wake-ups are almost all this: the safety PLC's 10 ms heartbeat, every
        node's 100 ms one (docs/realtime_idle.md)."""
        due = self._heartbeat_due_us
        if (
            due is None
            or now_us < due
            or self.nmt_state == OPERATIONAL
            or self._consumed
            or self.sdo.transfer is not None
            or self.firmware_due_us(now_us) is not None
        ):
            return None
        self._run_timers(now_us)  # the heartbeat only: nothing else of it can be due
        return self._heartbeat_due_us

    def _run_timers(self, now_us: int) -> None:
        due = self._heartbeat_due_us
        if due is not None and now_us >= due:
            self._send(c.HEARTBEAT_BASE + self.node_id, c.heartbeat_frame(self.nmt_state))
            period_us = self.store.get(0x1017, 0) * 1000
            # exact period on a stepped clock; no burst of catch-up frames in real time
            self._heartbeat_due_us = (
                due + period_us if now_us - due < period_us else (now_us + period_us)
            )
        consumer_ms = self._consumer_ms
        for node, last_us in self._consumed.items():
            limit_us = consumer_ms.get(node, 0) * 1000
            if limit_us and node not in self._lost and now_us - last_us > limit_us:
                self._lost.add(node)
                self.emcy(EmcyCode.HEARTBEAT_ERROR, ErrorRegisterBit.COMMUNICATION, bytes((node,)))
                self._error_behaviour(COMMUNICATION_ERROR)
                self.on_heartbeat_lost(node)
        sdo = self.sdo
        if sdo.transfer is not None:  # an open SDO transfer's timeout
            sdo.check_timeout(now_us)

    def _load_consumers(self) -> None:
        """The consumer heartbeat times of 0x1016 by node (the first entry of a node with a
        time counts, as the monitoring always read them)."""
        consumer_ms: dict[int, int] = {}
        for sub in range(1, self._consumer_slots() + 1):
            word = self.store.get(0x1016, sub)
            node = (word >> 16) & 0x7F
            if node and word & 0xFFFF:
                consumer_ms.setdefault(node, word & 0xFFFF)
        self._consumer_ms = consumer_ms

    def _consumer_slots(self) -> int:
        return self.store.get(0x1016, 0) if (0x1016, 0) in self.store.entries else 0

    def _on_heartbeat(self, can_id: int, data: bytes) -> None:
        node = can_id - c.HEARTBEAT_BASE
        self._consumed[node] = self.clock.now_us
        if node in self._lost:
            self._lost.discard(node)
            if not self._lost and EmcyCode.HEARTBEAT_ERROR in self.errors:
                self._drop_errors(lambda code: code == EmcyCode.HEARTBEAT_ERROR)

    def _refresh_subscriptions(self) -> None:
        """(Re)subscribe RPDO and consumed-heartbeat CAN-IDs after a configuration change."""
        self._load_consumers()
        port = self.port
        if port is None:
            return
        for can_id, handler in self._rpdo_handlers.items():
            port.unsubscribe(can_id, handler)
        self._rpdo_handlers = {}
        for channel in self.pdo.rpdos:
            if channel.valid:
                handler = self._rpdo_handler(channel)
                self._rpdo_handlers[channel.can_id] = handler
                port.subscribe(channel.can_id, handler)
        for sub in range(1, self._consumer_slots() + 1):
            word = self.store.get(0x1016, sub)
            node = (word >> 16) & 0x7F
            if node and word & 0xFFFF:
                handler = self._on_heartbeat
                self._rpdo_handlers[c.HEARTBEAT_BASE + node] = handler
                port.subscribe(c.HEARTBEAT_BASE + node, handler)

    def _rpdo_handler(self, channel: PdoChannel):
        def handle(can_id: int, data: bytes) -> None:
            self.pdo.on_rpdo(channel, data)

        return handle

    def _install_communication_rules(self) -> None:
        store = self.store
        store.set(0x1018, 4, self.serial_number)

        def clear_history(value: int) -> None:
            if value != 0:
                raise SdoAbortError(SdoAbort.INVALID_VALUE, "only 0 clears the error history")

        def sync_cob(value: int) -> None:
            if value != c.SYNC_ID:
                raise SdoAbortError(
                    SdoAbort.INVALID_VALUE, "the device consumes SYNC on 0x080 only"
                )

        def consumer_rule(sub: int):
            def check(value: int) -> None:
                node, time_ms = (value >> 16) & 0xFF, value & 0xFFFF
                if value >> 24 or node > 127:
                    raise SdoAbortError(
                        SdoAbort.INVALID_VALUE, "bits 24-31 are reserved, node IDs are 1..127"
                    )
                if not node or not time_ms:
                    return  # an unused entry
                for other in range(1, self._consumer_slots() + 1):
                    word = store.get(0x1016, other)
                    if other != sub and (word >> 16) & 0xFF == node and word & 0xFFFF:
                        raise SdoAbortError(
                            SdoAbort.PARAMETER_INCOMPATIBILITY,
                            f"node {node} is already monitored (sub {other})",
                        )

            return check

        def emcy_cob(value: int) -> None:
            if value & c.COB_ID_EXTENDED:
                raise SdoAbortError(SdoAbort.INVALID_VALUE, "29-bit CAN-IDs not supported")
            current = store.get(0x1014, 0)
            valid = not value & c.COB_ID_INVALID
            if valid and not current & c.COB_ID_INVALID and (value ^ current) & 0x7FF:
                raise SdoAbortError(
                    SdoAbort.CANNOT_STORE_DEVICE_STATE, "set bit 31 before changing the CAN-ID"
                )
            if valid and _restricted(value & 0x7FF):
                raise SdoAbortError(
                    SdoAbort.INVALID_VALUE, f"restricted CAN-ID 0x{value & 0x7FF:03X}"
                )

        store.validate(0x1003, 0, clear_history)
        store.validate(0x1014, 0, emcy_cob)
        store.on_write(
            0x1003,
            0,
            lambda v: [
                store.set(0x1003, i, 0) for i in range(1, 9) if (0x1003, i) in store.entries
            ],
        )
        store.validate(0x1005, 0, sync_cob)
        store.on_write(0x1017, 0, lambda v: self._restart_heartbeat())
        for channel in self.pdo.rpdos:
            store.on_write(channel.comm_index, 1, lambda v: self._refresh_subscriptions())
        for sub in range(1, self._consumer_slots() + 1):
            store.validate(0x1016, sub, consumer_rule(sub))
            store.on_write(0x1016, sub, lambda v: self._refresh_subscriptions())
