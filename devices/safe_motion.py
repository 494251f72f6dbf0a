"""The drive side of the cell's safety: the PLC's command in, the drive's safe speed out.

Shared by every drive kind (BLDC drives, stepper cards). A drive commissioned
with ``safety_plc_node`` consumes the PLC's command SRDO as its SRDO 2,
produces its speed as its SRDO 1 (``hil.protocols.safe_motion`` has the
payloads and the timing) and monitors the PLC's heartbeat with the same time
as the SCT. From that it derives what the drive must do, and tells the drive
through ``drive.apply_safety(stop, limit_mm_s)`` whenever it changes:

- ES (CiA 402 quick stop, then enabling refused) when the command says ES,
  when the command consumer is in its safe state (SCT, SRVT, inverse, length,
  GFC; latched until the node re-enters operational), when the PLC's
  heartbeat is lost, and while no valid command has arrived since the node
  became operational (a safety drive does not move without permission);
- OS (halt with the profile deceleration, hold standstill, power kept) when
  the command says OS; released when the command does;
- a speed limit (mm/s per axis) the drive's own loops enforce: it clamps the
  commanded speed, and ``clamp`` raises EMCY 0xFF03 when the host asks for
  more (once per episode; the error clears when the host asks for less).

Every stop onset sends EMCY 0xFF04 (byte 0 = 1 OS / 2 ES, byte 1 = cause),
except the "no command yet" state of start-up; the error is active until the
stop ends (then EMCY 0x0000 once no other error is left). A drive that is not
commissioned (``safety_plc_node = 0``) has its SRDOs off and no limits.
"""

from __future__ import annotations

from devices.canopen.srdo import SrdoSetup
from hil.params import Param
from hil.protocols import safe_motion as sm
from hil.protocols import srdo as s
from hil.protocols.cia301 import EmcyCode, ErrorRegisterBit, NmtState
from hil.protocols.safe_motion import SafetyCommand, StateBit, Stop, StopCause


#: the cell parameter that commissions a drive kind into the PLC's safety configuration
#: (shared by every SafeMotionDrive kind's PARAMS)
SAFETY_PLC_NODE_PARAM = Param(
    int,
    0,
    0,
    s.MAX_DEFAULT_NODE_ID,
    doc="commissioned into the PLC's safety configuration (0: not); not the device's own node ID",
)


class SafeMotion:
    def __init__(self, device, plc_node: int = 0):
        if device.srdo is None:
            raise ValueError(f"{device.kind} has no SRDO objects")
        if plc_node and not 1 <= plc_node <= s.MAX_DEFAULT_NODE_ID:
            raise ValueError(f"safety_plc_node {plc_node}: a PLC node-ID 1..64 (0 = none)")
        if plc_node == device.node_id:
            raise ValueError(f"safety_plc_node {plc_node} is the drive's own node-ID")
        self.device = device
        self.plc_node = plc_node
        self.stop = Stop.NONE
        self.cause = StopCause.NONE
        self.limit_mm_s: float | None = None
        self.heartbeat_lost = False
        self.clamping = False
        if plc_node:
            device.srdo.commission(*self._commissioning())
        self.refresh()

    @property
    def commissioned(self) -> bool:
        return bool(self.plc_node)

    def _commissioning(self):
        node = self.device.node_id
        speed = SrdoSetup(
            sm.SAFE_SPEED_SRDO,
            s.DIRECTION_TX,
            sm.REFRESH_MS,
            sm.SRVT_MS,
            s.default_cob_ids(1, node),
            sm.safe_speed_mapping(),
        )
        command = SrdoSetup(
            sm.COMMAND_SRDO,
            s.DIRECTION_RX,
            sm.SCT_MS,
            sm.SRVT_MS,
            s.default_cob_ids(1, self.plc_node),
            sm.command_mapping(),
        )
        heartbeat = {(0x1016, 1): self.plc_node << 16 | sm.SCT_MS}
        return [speed, command], heartbeat

    # --- inputs (the device forwards its hooks) ----------------------------------------
    def on_heartbeat_lost(self, node: int) -> None:
        if node == self.plc_node:
            self.heartbeat_lost = True
            self.refresh()

    def on_nmt_change(self) -> None:
        self.heartbeat_lost = False  # monitoring restarts with the PLC's next heartbeat
        self.refresh()

    def refresh(self) -> None:
        """Recompute stop and limit from the consumer's state and the last valid command."""
        stop, cause, limit = self._required()
        if (stop, limit) == (self.stop, self.limit_mm_s) and cause == self.cause:
            return
        onset = stop != Stop.NONE and (stop != self.stop or cause != self.cause)
        self.stop, self.cause, self.limit_mm_s = stop, cause, limit
        if onset and cause != StopCause.NO_COMMAND_YET:
            self.device.emcy(
                sm.SAFETY_STOP_EMCY, ErrorRegisterBit.DEVICE_PROFILE, bytes((int(stop), int(cause)))
            )
        self.device.apply_safety(stop, limit)
        if stop == Stop.NONE:
            self.device.clear_errors((sm.SAFETY_STOP_EMCY,))
        if not self.clamping:
            self._drop_clamp_error()
        self._write_status()

    def _required(self) -> tuple[Stop, StopCause, float | None]:
        if not self.commissioned:
            return Stop.NONE, StopCause.NONE, None
        device = self.device
        state = device.srdo.consumer_state(sm.COMMAND_SRDO)
        if device.nmt_state != NmtState.OPERATIONAL or state == 1:
            return Stop.ES, StopCause.NO_COMMAND_YET, 0.0
        if state == 3:
            return Stop.ES, StopCause.SRDO_SAFE_STATE, 0.0
        if self.heartbeat_lost:
            return Stop.ES, StopCause.HEARTBEAT_LOST, 0.0
        command = self.command()
        limit = None if command.speed_limit_mm_s == sm.NO_LIMIT else float(command.speed_limit_mm_s)
        if command.stop != Stop.NONE:
            return command.stop, StopCause.COMMAND, limit
        return Stop.NONE, StopCause.NONE, limit

    def command(self) -> SafetyCommand:
        get = self.device.store.get
        return SafetyCommand(
            get(sm.SAFETY_COMMAND, 1),
            Stop(min(get(sm.SAFETY_COMMAND, 2), 2)),
            get(sm.SAFETY_COMMAND, 3),
            get(sm.SAFETY_COMMAND, 4),
        )

    # --- the drive's loops ----------------------------------------------------------------
    def clamp(self, requested_mm_s: float) -> float:
        """The speed the drive may command (mm/s, signed), noting when the host asks for more."""
        limit = self.limit_mm_s
        asks_more = limit is not None and abs(requested_mm_s) > limit
        if asks_more != self.clamping:
            self.set_clamping(asks_more)
        if not asks_more:
            return requested_mm_s
        return limit if requested_mm_s > 0 else -limit

    def set_clamping(self, clamping: bool) -> None:
        """EMCY 0xFF03 when clamping starts; the error is gone when it ends."""
        if clamping == self.clamping:
            return
        self.clamping = clamping
        if clamping:
            limit = round(self.limit_mm_s or 0)
            self.device.emcy(
                sm.SPEED_LIMIT_EXCEEDED_EMCY,
                ErrorRegisterBit.DEVICE_PROFILE,
                limit.to_bytes(2, "little"),
            )
        else:
            self._drop_clamp_error()

    def _drop_clamp_error(self) -> None:
        self.device.clear_errors((sm.SPEED_LIMIT_EXCEEDED_EMCY,))

    def report(self, speed_mm_s: float) -> None:
        """The drive's measured speed for the next safe-speed SRDO (and 0x2313)."""
        values = self.device.store.values
        values[(sm.SAFE_SPEED, 1)] = sm.speed_field(speed_mm_s)
        self._write_status()

    def _write_status(self) -> None:
        """0x2313 (safe speed's limit and state bits) and 0x2314 (the stop, its cause and
        the consumer's state): every SYNC, so plain ints and keys built once."""
        values = self.device.store.values
        limit = _NO_LIMIT if self.limit_mm_s is None else _speed_field(self.limit_mm_s)
        srdo = self.device.srdo
        state = srdo.consumer_state(_COMMAND_SRDO)
        stop = int(self.stop)
        bits = _CONSUMER_BITS.get(state, 0) | _STOP_BITS[stop]
        if self.clamping:
            bits |= _CLAMPING_BIT
        values[_LIMIT_KEY] = limit
        values[_BITS_KEY] = bits
        values[_STOP_KEY] = stop
        values[_STATUS_LIMIT_KEY] = limit
        values[_CONSUMER_KEY] = state if self.commissioned else 0
        values[_CAUSE_KEY] = int(self.cause)
        monitor = srdo.consumer(_COMMAND_SRDO)
        reason = 0
        if monitor is not None and monitor.safe_state:
            reason = int(s.SAFE_STATE_EMCY[monitor.reason])
        elif self.heartbeat_lost:
            reason = _HEARTBEAT_ERROR
        values[_REASON_KEY] = reason


# _write_status's constants, bound once: enum members and their hashes cost a Python call
_NO_LIMIT, _speed_field, _COMMAND_SRDO = sm.NO_LIMIT, sm.speed_field, sm.COMMAND_SRDO
_CONSUMER_BITS = {2: int(StateBit.COMMAND_VALID), 3: int(StateBit.SAFE_STATE)}
_STOP_BITS = (0, int(StateBit.OS_HALT), int(StateBit.ES_QUICK_STOP))  # by Stop's value
_CLAMPING_BIT = int(StateBit.CLAMPING)
_HEARTBEAT_ERROR = int(EmcyCode.HEARTBEAT_ERROR)
_LIMIT_KEY, _BITS_KEY = (sm.SAFE_SPEED, 2), (sm.SAFE_SPEED, 3)
_STOP_KEY, _STATUS_LIMIT_KEY, _CONSUMER_KEY, _CAUSE_KEY, _REASON_KEY = (
    (sm.SAFE_MOTION_STATUS, sub) for sub in range(1, 6)
)


class NotCommissioned:
    """What a drive's ``safety`` is while the drive is being built (the firmware may ask
    for a stop or a limit before the SRDO engine is ready): no stop, no limit."""

    stop = Stop.NONE
    limit_mm_s = None
    clamping = False
    commissioned = False


class SafeMotionDrive:
    """Mixin of the drive kinds: the device base's hooks reach ``self.safety`` (a
    :class:`SafeMotion`); the drive implements ``apply_safety(stop, limit_mm_s)``."""

    safety: SafeMotion

    def on_srdo_data(self, number: int) -> None:
        self.safety.refresh()

    def on_srdo_safe_state(self, number: int, reason: str) -> None:
        self.safety.refresh()

    def on_heartbeat_lost(self, node: int) -> None:
        self.safety.on_heartbeat_lost(node)

    def on_nmt_change(self, old, new) -> None:
        self.safety.on_nmt_change()
