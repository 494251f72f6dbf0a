"""Virtual safety PLC (node 1): wired safety inputs, the mode monitor, the command SRDO.

Objects, SRDOs and the meaning of each input: ``hil.protocols.safety_plc_od``.
The logic itself is ``safety.modes.SafetyMonitor`` (pure); this module is its
I/O: every device step is one PLC scan.

A scan reads the wired inputs (``inputs``, set by the world), the drives' safe
speeds (consumed SRDOs) and the contact force (JR3 force frames, a monitored
non-safe input), derives the effective safeguards, steps the monitor, and
publishes the result: the command SRDO (sent at once when it changes, else on
its 10 ms refresh), the status objects for the TPDOs, and an EMCY for every
event the monitor reports. An emergency stop cause is also signalled with a
GFC (0x001) the moment it appears, so every consumer on the bus is in its safe
state without waiting for the command frame to be checked; recovering from it
takes an NMT restart of the drives, as a real e-stop reset does.

In NMT operational only; before, the PLC sends nothing safety-related and the
drives (no valid command) do not move. The monitor's mode survives NMT changes
and starts in M1 at power-on and reset.

Scan watchdog. The SRDO producer and the heartbeat run on the device's timer
path, not in the scan, so a scan that hangs (or raises at every step while
0x1029:2 says "no change") would leave them repeating the last command
forever: an e-stop pressed meanwhile would never be sent. The watchdog is the
SRDO engine's producer guard, asked at every step apart from the scan (as a
hardware watchdog is apart from the CPU): once no scan has completed for
longer than 0x2460:1 (default 5 ms, 1..24 ms) it stops every produced SRDO
(refresh and event alike), sends EMCY 0x6010 (error register bit 0; info bytes
0-1 the ms since the last completed scan, 2-3 the watchdog time), sets
0x2460:2 and runs no scan any more. Consumed SRDOs, heartbeat, SDO and EMCY go
on, so the drives' consumers time out and reach their safe state within one
SCT of the last pair, and the cause is on the bus. It holds through NMT stop,
pre-operational and start (the drives, without a first pair, stay disabled)
and through reset communication; only NMT reset node, the application's reset,
clears it: a frozen safety controller does not resume by itself.

Why 5 ms: longer than a scan period (one SYNC: 1 ms by the EDS, 4 ms in
cell_safety), so a scan that is merely due never trips it; below half the
10 ms refresh, so at most one stale pair follows a freeze and a frozen PLC's
drives are safe within 5 ms + one scan + SCT of the freeze. The limit, 24 ms,
keeps it below the consumers' 25 ms SCT. Why 0x6010: it is CiA 301's class
6xxx (device software) refined as "software reset (watchdog)" by the CiA 402
/ IEC 61800-7-201 table, so generic tools name it a watchdog; 0xFF10..0xFF3x
are the safety monitor's events (``safety.modes.EventCode``), and a dead scan
is not an event of the monitor but the loss of it. The PLC does not reset
itself (it holds); the reset is the operator's NMT reset node.

Fault injection (``inject``): ``scan_freeze`` (optional ``duration_ms``, a
positive integer; without it, until ``scan_resume``) stops the scan from the
next step on; ``scan_resume`` ends a freeze (an expired watchdog stays
expired); ``silence`` / ``unsilence`` cut and restore the PLC's transmitter.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from devices.canopen.node import CanopenDevice
from devices.canopen.srdo import SrdoSetup
from hil.clock import DeviceClock
from hil.params import REQUIRED, Param, ParamError, check_params
from hil.protocols import jr3_can
from hil.protocols import safe_motion as sm
from hil.protocols import safety_plc_od as od
from hil.protocols import srdo as s
from hil.protocols.cia301 import EmcyCode, ErrorRegisterBit, NmtState, SdoAbort, SdoAbortError
from safety.modes import EventCode, Mode, MonitorInputs, SafetyMonitor, StopRequest
from safety.safeguards import Safeguard

_STOP_CAUSES = {code for code in EventCode if code >= 0xFF20}
# the scan's keys and masks, bound once (the per-scan path)
_INPUT_KEYS = tuple((od.INPUTS, sub) for sub in range(1, 9))
_STATUS_KEYS = tuple((od.STATUS, sub) for sub in range(1, 13))
_COMMAND_SPEED, _COMMAND_FORCE = (sm.SAFETY_COMMAND, 3), (sm.SAFETY_COMMAND, 4)
_SAFEGUARDS_INSTALLED = (od.SAFEGUARDS_INSTALLED, 0)
_NO_SPEED_MONITORING = ~int(Safeguard.SPEED_MONITORING)
_NO_FORCE_TORQUE_SENSOR = ~int(Safeguard.FORCE_TORQUE_SENSOR)
_REJECTIONS = {code for code in EventCode if code.name.startswith("REJECT_")}
DEFAULT_SAFEGUARDS = od.DEFAULT_SAFEGUARDS  # everything M1..M3 require
SAFEGUARDS_MAX = (1 << 20) - 1  # five categories of four bits (safety.safeguards)


@dataclass
class PlcInputs:
    """The PLC's wired inputs, as the world sets them (distances in metres)."""

    estop_pressed: bool = False
    enabling_held: bool = False
    mode_selector: int = 0  # 0 = no selector position / not fitted
    light_curtain_interrupted: bool = False
    safety_mat_occupied: bool = False
    scanner_distance_m: float = 10.0


class SafetyPlc(CanopenDevice):
    kind = "safety_plc"
    protocol = "CANopen + CANopen Safety (SRDO, GFC)"
    DEFAULT_NODE_IDS = (1,)

    #: the cell parameters (``[[device]]`` keys) and what each accepts; also the
    #: constructor's keyword arguments. monitored_nodes are distinct and not the PLC's own.
    PARAMS = {
        "monitored_nodes": Param(
            list,
            list(od.MONITORED_NODES),
            length=(0, od.MAX_MONITORED),
            item=Param(int, REQUIRED, 1, s.MAX_DEFAULT_NODE_ID),
            doc="drives whose safe-speed SRDO it consumes (node IDs with default SRDO COB-IDs)",
        ),
        "force_sensor_node": Param(
            int, 0x20, 0, 127, doc="JR3 bridge for the contact force (0: none)"
        ),
        "safeguards": Param(
            int,
            DEFAULT_SAFEGUARDS,
            0,
            SAFEGUARDS_MAX,
            doc="installed safeguards (safety.safeguards, a 20-bit word)",
        ),
    }

    def __init__(
        self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None, **params
    ):
        """``params``: :attr:`PARAMS` (a bad one raises a ValueError naming it)."""
        params = check_params(self.PARAMS, params)
        nodes = params["monitored_nodes"]
        if len(set(nodes)) != len(nodes) or node_id in nodes:
            raise ParamError(
                "monitored_nodes",
                f"{nodes}: distinct node IDs other than the PLC's own ({node_id})",
            )
        super().__init__(node_id, clock, serial_number)
        self.monitored_nodes = nodes
        #: (consumer SRDO number, the drive's safe-speed key) of each monitored node, by k
        self._speed_keys = tuple((k + 2, (od.drive_speed_index(k), 1)) for k in range(len(nodes)))
        self.force_sensor_node = params["force_sensor_node"]
        self.safeguards = params["safeguards"]
        self.inputs = PlcInputs()
        self.monitor = SafetyMonitor()
        self._force_handler = None
        self.srdo.commission(*self._commissioning())
        self.srdo.producer_guard = self._scan_watchdog
        self.firmware_reset()
        self.store.validate(od.SAFEGUARDS_INSTALLED, 0, self._pre_operational_only)
        self.store.validate(od.SCAN_WATCHDOG, 1, self._pre_operational_only)
        self.store.on_write(od.MODE_REQUEST, 0, self._on_mode_request)
        self.store.on_write(od.FORCE_INPUT, 1, lambda v: self._subscribe_force())

    def _commissioning(self):
        setups = [
            SrdoSetup(
                1,
                s.DIRECTION_TX,
                sm.REFRESH_MS,
                sm.SRVT_MS,
                s.default_cob_ids(1, self.node_id),
                sm.command_mapping(),
            )
        ]
        extra = {}
        for k in range(od.MAX_MONITORED):
            number = k + 2
            if k < len(self.monitored_nodes):
                node = self.monitored_nodes[k]
                setups.append(
                    SrdoSetup(
                        number,
                        s.DIRECTION_RX,
                        sm.SCT_MS,
                        sm.SRVT_MS,
                        s.default_cob_ids(1, node),
                        sm.safe_speed_mapping(od.drive_speed_index(k)),
                    )
                )
            else:
                node = 0
                extra[(s.comm_param_index(number), 1)] = s.DIRECTION_INVALID
            extra[(od.MONITORED_DRIVES, k + 1)] = node
        return setups, extra

    # --- firmware --------------------------------------------------------------------
    def firmware_reset(self) -> None:
        self.monitor = SafetyMonitor()
        self.store.set(od.SAFEGUARDS_INSTALLED, 0, self.safeguards)
        self.store.set(od.FORCE_INPUT, 1, self.force_sensor_node)
        self._request: int | None = None
        self._last_selector = 0
        self._force_n = 0.0
        self._force_us: int | None = None
        self._published: tuple | None = None
        self.rejected_requests = 0
        self.stops = 0
        self._last_event = 0
        self._scan_done_us: int | None = None  # None: not watching (not operational)
        self._freeze_ends_us: float | None = None  # None: scanning; inf: until resumed
        self.scan_watchdog_expired = False
        self._write_command(self.monitor.mode, StopRequest.OS, 0.0, 0.0)
        self._subscribe_force()

    def attach(self, port) -> None:
        super().attach(port)
        self._subscribe_force()

    def _pre_operational_only(self, value) -> None:
        if self.nmt_state == NmtState.OPERATIONAL:
            raise SdoAbortError(
                SdoAbort.CANNOT_STORE_DEVICE_STATE,
                "safety parameters change only in pre-operational",
            )

    def _on_mode_request(self, value: int) -> None:
        self._request = value or None

    def _subscribe_force(self) -> None:
        port = self.port
        if port is None:
            return
        if self._force_handler is not None:
            port.unsubscribe(*self._force_handler)
            self._force_handler = None
        node = self.store.get(od.FORCE_INPUT, 1)
        if node:
            cob = jr3_can.cob_id(jr3_can.Op.FORCES, node)
            self._force_handler = (cob, self._on_force)
            port.subscribe(cob, self._on_force)

    def _on_force(self, can_id: int, data: bytes) -> None:
        if len(data) != 8:
            return  # not a force frame of the dialect (8 bytes): ignored, the stream goes stale
        counts, _counter = jr3_can.decode_data(data)
        scales = [self.store.get(od.FORCE_INPUT, sub) for sub in (2, 3, 4)]
        forces = [n * fs / jr3_can.FULL_SCALE_COUNTS for n, fs in zip(counts, scales)]
        self._force_n = math.sqrt(sum(f * f for f in forces))
        self._force_us = self.clock.now_us

    # --- the scan ----------------------------------------------------------------------
    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: the PLC scans every tick in operational; outside it nothing runs
        (no scan, the watchdog not watching), so nothing is due until a frame."""
        return now_us if self.nmt_state == NmtState.OPERATIONAL else None

    def step(self, now_us: int) -> None:
        if self.nmt_state != NmtState.OPERATIONAL or self.scan_watchdog_expired:
            return
        if self._freeze_ends_us is not None:
            if now_us < self._freeze_ends_us:
                return  # frozen: nothing read, nothing published, no completion
            self._freeze_ends_us = None
        self._scan(now_us)
        self._scan_done_us = now_us  # only a scan that reached its end

    def _scan_watchdog(self, now_us: int) -> bool:
        """The SRDO producer guard: may the PLC's SRDOs move? Trips the watchdog."""
        if self.scan_watchdog_expired:
            return False
        if self.nmt_state != NmtState.OPERATIONAL:
            self._scan_done_us = None
            return True
        if self._scan_done_us is None:
            self._scan_done_us = now_us  # watching from NMT start
        since_us = now_us - self._scan_done_us
        limit_ms = self.store.get(od.SCAN_WATCHDOG, 1)
        if since_us <= limit_ms * 1000:
            return True
        self.scan_watchdog_expired = True
        self.store.set(od.SCAN_WATCHDOG, 2, 1)
        self.emcy(
            EmcyCode.SOFTWARE_RESET_WATCHDOG,
            ErrorRegisterBit.GENERIC,
            struct.pack("<HH", min(0xFFFF, since_us // 1000), limit_ms),
        )
        return False

    def _force_valid(self, now_us: int) -> bool:
        timeout_us = self.store.get(od.FORCE_INPUT, 5) * 1000
        return (
            self.store.get(od.FORCE_INPUT, 1) != 0
            and self._force_us is not None
            and now_us - self._force_us <= timeout_us
        )

    def drive_speeds_mm_s(self) -> dict[int, int | None]:
        """Each monitored node's last valid safe speed (None: none or consumer in safe state)."""
        speeds = {}
        for k, node in enumerate(self.monitored_nodes):
            state = self.srdo.consumer_state(k + 2)
            speeds[node] = self.store.get(od.drive_speed_index(k), 1) if state == 2 else None
        return speeds

    def _arm_speed(self) -> tuple[int, bool]:
        """(the fastest valid safe speed of the monitored drives, 0 if none; are all of them
        valid): what ``drive_speeds_mm_s`` gives the scan, without its dictionary (the
        per-scan path; ``ReferenceSafetyPlc`` asks ``drive_speeds_mm_s``)."""
        consumer_state, values = self.srdo.consumer_state, self.store.values
        fastest = None
        all_valid = True
        for number, key in self._speed_keys:
            if consumer_state(number) == 2:
                speed = values[key]
                if fastest is None or speed > fastest:  # max(): the first of equal speeds
                    fastest = speed
            else:
                all_valid = False
        return (0 if fastest is None else fastest), all_valid

    def _scan(self, now_us: int) -> None:
        inputs, store = self.inputs, self.store
        arm_speed, all_valid = self._arm_speed()
        effective = store.values[_SAFEGUARDS_INSTALLED]
        if not all_valid:
            effective &= _NO_SPEED_MONITORING
        force_valid = self._force_valid(now_us)
        if not force_valid:
            effective &= _NO_FORCE_TORQUE_SENSOR
        allowance_m = (store.get(od.SEPARATION, 1) * 1e-3) * (store.get(od.SEPARATION, 2) * 1e-3)
        distance_m = inputs.scanner_distance_m
        request = self._request
        self._request = None
        if inputs.mode_selector and inputs.mode_selector != self._last_selector:
            request = inputs.mode_selector
        self._last_selector = inputs.mode_selector
        presence = set()
        if inputs.light_curtain_interrupted:
            presence.add("light_curtain")
        if inputs.safety_mat_occupied:
            presence.add("safety_mat")
        out = self.monitor.step(
            MonitorInputs(
                arm_speed_mm_s=float(arm_speed),
                human_distance_m=distance_m - allowance_m,
                safeguards_installed=effective,
                force_n=self._force_n if force_valid else 0.0,
                estop_pressed=inputs.estop_pressed,
                enabling_switch_held=inputs.enabling_held,
                mode_request=None if request is None else Mode(request),
                presence=frozenset(presence),
            )
        )
        self._write_inputs(distance_m, force_valid)
        store.set(od.SAFEGUARDS_EFFECTIVE, 0, effective)
        self._publish(out)
        self._write_status(out, distance_m, arm_speed)

    def _publish(self, out) -> None:
        es_onset = (
            out.stop_request == StopRequest.ES
            and self.store.get(sm.SAFETY_COMMAND, 2) != StopRequest.ES
        )
        if es_onset:
            self.srdo.send_gfc()
        for event in out.events:
            self._report(event)
        if out.stop_request == StopRequest.NONE:
            self.clear_errors(_STOP_CAUSES)
        command = (out.active_mode, out.stop_request, out.speed_limit_mm_s, out.force_limit_n)
        if command != self._published:
            if (
                self._published is not None
                and out.stop_request != StopRequest.NONE
                and (self._published[1] == StopRequest.NONE)
            ):
                self.stops += 1
            self._published = command
            self._write_command(*command)
            self.srdo.send_now(1)

    def _report(self, event) -> None:
        code = int(event.code)
        self._last_event = code
        if event.code in _REJECTIONS:
            self.rejected_requests += 1
        info = bytes((int(self.monitor.mode), int(self.monitor.stop)))
        if code in _STOP_CAUSES:
            if code not in self.errors:
                self.emcy(code, ErrorRegisterBit.DEVICE_PROFILE, info)
        else:
            self.emcy_event(code, info)

    def _write_command(self, mode, stop, speed_mm_s: float, force_n: float) -> None:
        values = self.store.values
        values[(sm.SAFETY_COMMAND, 1)] = int(mode)
        values[(sm.SAFETY_COMMAND, 2)] = int(stop)
        values[(sm.SAFETY_COMMAND, 3)] = (
            sm.NO_LIMIT if math.isinf(speed_mm_s) else (sm.speed_field(speed_mm_s))
        )
        values[(sm.SAFETY_COMMAND, 4)] = (
            sm.NO_LIMIT if math.isinf(force_n) else (sm.speed_field(force_n))
        )

    def _write_inputs(self, distance_m: float, force_valid: bool) -> None:
        """0x2201 (the inputs as read this scan), every scan: keys built once."""
        values, i = self.store.values, self.inputs
        k1, k2, k3, k4, k5, k6, k7, k8 = _INPUT_KEYS
        values[k1] = int(i.estop_pressed)
        values[k2] = int(i.enabling_held)
        values[k3] = int(i.mode_selector)
        values[k4] = int(i.light_curtain_interrupted)
        values[k5] = int(i.safety_mat_occupied)
        values[k6] = int(min(0xFFFF, max(0, round(distance_m * 1000))))
        values[k7] = int(min(0xFFFF, round(self._force_n * 10)))
        values[k8] = int(force_valid)

    def _write_status(self, out, distance_m: float, arm_speed: int) -> None:
        """0x2202 (mode, stop, level, command, counters), every scan: keys built once."""
        values = self.store.values
        pending = out.pending_mode
        k = _STATUS_KEYS
        values[k[0]] = int(out.active_mode)
        values[k[1]] = int(out.stop_request)
        values[k[2]] = out.interaction_level
        values[k[3]] = 0 if pending is None else int(pending)
        values[k[4]] = values[_COMMAND_SPEED]
        values[k[5]] = values[_COMMAND_FORCE]
        values[k[6]] = min(0xFFFF, max(0, round(distance_m * 1000)))
        values[k[7]] = arm_speed
        values[k[8]] = self._last_event
        values[k[9]] = min(0xFFFF, self.rejected_requests)
        values[k[10]] = min(0xFFFF, self.stops)
        values[k[11]] = min(0xFFFF, round(self._force_n * 10))

    # --- faults and truth ------------------------------------------------------------
    def inject(self, fault: str, **params) -> None:
        if fault == "scan_freeze":
            self._freeze_ends_us = self._freeze_end(params)
            return
        if fault == "scan_resume":
            self._freeze_ends_us = None
            return
        if fault == "silence":
            self.port = _Silenced(self.port)  # the node stops sending anything
        elif fault == "unsilence":
            if isinstance(self.port, _Silenced):
                self.port = self.port.port
        else:
            super().inject(fault, **params)

    def _freeze_end(self, params: dict) -> float:
        unknown = sorted(set(params) - {"duration_ms"})
        if unknown:
            raise ValueError(
                f"{self.kind} node {self.node_id}: scan_freeze takes only "
                f"duration_ms, not {', '.join(unknown)}"
            )
        if "duration_ms" not in params:
            return math.inf
        duration = params["duration_ms"]
        if isinstance(duration, bool) or not isinstance(duration, int) or duration < 1:
            raise ValueError(
                f"{self.kind} node {self.node_id}: scan_freeze duration_ms "
                f"{duration!r}: a whole number of ms >= 1"
            )
        return self.clock.now_us + duration * 1000

    def world_state(self) -> dict[str, float]:
        return {
            "mode": float(self.monitor.mode),
            "stop": float(self.monitor.stop),
            "force_n": self._force_n,
        }


class ReferenceSafetyPlc(SafetyPlc):
    """The PLC's scan I/O as it was before its keys were built once: the monitored speeds
    as ``drive_speeds_mm_s``'s dictionary, 0x2201 and 0x2202 written from (sub, value)
    tables. Not a device kind: the reference ``tests/test_plc_fast_vs_reference.py``
    holds :class:`SafetyPlc` to (the same dictionary, frames and monitor state on the same
    inputs and SRDO stream)."""

    def _arm_speed(self) -> tuple[int, bool]:
        speeds = self.drive_speeds_mm_s()
        arm_speed = max((v for v in speeds.values() if v is not None), default=0)
        return arm_speed, not any(v is None for v in speeds.values())

    def _write_inputs(self, distance_m: float, force_valid: bool) -> None:
        values, i = self.store.values, self.inputs
        for sub, value in (
            (1, i.estop_pressed),
            (2, i.enabling_held),
            (3, i.mode_selector),
            (4, i.light_curtain_interrupted),
            (5, i.safety_mat_occupied),
            (6, min(0xFFFF, max(0, round(distance_m * 1000)))),
            (7, min(0xFFFF, round(self._force_n * 10))),
            (8, force_valid),
        ):
            values[(od.INPUTS, sub)] = int(value)

    def _write_status(self, out, distance_m: float, arm_speed: int) -> None:
        values = self.store.values
        speed = self.store.get(sm.SAFETY_COMMAND, 3)
        for sub, value in (
            (1, int(out.active_mode)),
            (2, int(out.stop_request)),
            (3, out.interaction_level),
            (4, 0 if out.pending_mode is None else int(out.pending_mode)),
            (5, speed),
            (6, self.store.get(sm.SAFETY_COMMAND, 4)),
            (7, min(0xFFFF, max(0, round(distance_m * 1000)))),
            (8, arm_speed),
            (9, self._last_event),
            (10, min(0xFFFF, self.rejected_requests)),
            (11, min(0xFFFF, self.stops)),
            (12, min(0xFFFF, round(self._force_n * 10))),
        ):
            values[(od.STATUS, sub)] = value


class _Silenced:
    """A port that drops every frame the PLC sends (a cut wire at its transmitter)."""

    def __init__(self, port):
        self.port = port

    def send(self, can_id: int, data: bytes) -> None:
        pass

    def subscribe(self, can_id, handler) -> None:
        self.port.subscribe(can_id, handler)

    def unsubscribe(self, can_id, handler) -> None:
        self.port.unsubscribe(can_id, handler)
