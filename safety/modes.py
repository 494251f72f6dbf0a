"""Operating modes M1..M4 of a human-robot cell and the safety monitor that switches them.

Source: the safety monitoring system for human-robot cells.  Modes, from least
to most permissive:

- M1 manual, reduced speed, enabling switch held;
- M2 manual, programmed speed;
- M3 automatic / external;
- M4 automatic.

Each mode has permissive intervals for arm speed, acceleration, drive torque,
exerted force and human distance from the hazard, and a required safeguard set
(``safety.safeguards``).  ``DEFAULT_MODES`` is the source's case study (KUKA KR6):
speed M1 [0, 140], M2 [0, 250], M3 [0, 650] mm/s, M4 not authorised; force M1
<= 10, M2 <= 50, M3 <= 150 N; distance M1 [0.30, 1.10], M2 [1.10, 1.50], M3
[1.50, 2.00], M4 [2.00, inf) m.  The source gives no acceleration or torque
intervals: they default to unbounded (inf) and are checked when configured.
M4's speed/force are unbounded too -- it is not authorised, so never entered.

Only the lower distance bound is a condition: a human further away than a
mode's interval is safe for it (the upper bound is where the next mode begins).

Presence sensing (``ModeConfig.presence_stops``, inputs ``PRESENCE_INPUTS``):
besides the measured distance, switching devices report that someone *is*
somewhere -- ``"light_curtain"`` (interrupted) and ``"safety_mat"`` (occupied).
Each mode names the inputs that stop it.  Defaults: M1 none; M2 the mats;
M3 and M4 the curtain and the mats.  Why: the light curtain guards the
perimeter of automatic operation (nobody crosses it while the robot runs on its
own), the mats cover the collaboration zone (within 1.1 m, M1's distance
interval) and are muted in M1, where a person belongs there with the enabling
switch in hand; in M2 the person works beside the cell, so the curtain is
passed on purpose, but stepping onto the mats is not.  These are independent of
the distance input: a scanner may miss a second person the curtain sees.

Transition rules (``SafetyMonitor.step``):

- up (more permissive): only if authorised, human distance >= the target's
  minimum, no presence input of the target's ``presence_stops`` detecting
  someone and the target's safeguards installed (checked in that order); else
  rejected with a reason, mode unchanged.  Switching is immediate (the values are within the wider
  intervals already).
- down: the speed must first be within the target's interval; until it is the
  monitor outputs the target's speed limit and a SLOW_DOWN_REQUESTED event.
- non-consecutive (|target - mode| > 1): through an operational stop -- OS until
  standstill, then the target is entered and the stop released.  Gradual
  switching (one level per request) is the preferred path.
- human closer than the mode's minimum: back-up mode = the most permissive
  authorised mode whose distance minimum the human respects; one level down is a
  slow-down step-down, further down goes via OS; closer than every mode -> OS.
- severities: e-stop pressed -> ES; force above the mode's limit -> ES (treated
  as a collision); speed above limit by more than ``speed_overshoot`` (10 %),
  acceleration or torque above limit, a required safeguard lost, the enabling
  switch released in M1, human closer than every mode, a presence input of the
  mode's ``presence_stops`` detecting someone (light curtain interrupted, safety
  mat occupied) -> OS.  Speed above the
  limit within the overshoot -> SLOW_DOWN_REQUESTED (below the interval ->
  SPEED_UP_REQUESTED): the back-up reaction before any stop.
- ES is left only with the e-stop released, a mode request, standstill and the
  request's conditions met.  OS is left likewise (or by a pending
  non-consecutive target); an OS caused only by releasing the enabling switch
  is hold-to-run and clears by itself when the switch is held again.
- an OS cause blocks a request only if it would hold in the *requested* mode
  too (the causes are evaluated for the target): the enabling switch released
  in M1 does not block a request for M2, and the person on the mats of a
  stopped M3 cell may still request M1 (mats muted) at standstill.  An OS a
  presence input caused is
  never left by a pending target alone (restart interlock: somebody crossed
  into the cell, so an explicit mode request must restart it).

Event codes (``EventCode``) are manufacturer-specific EMCY codes 0xFF10..0xFF31
(0xFF01/0xFF02 are taken by the CiA 402 drives): 0xFF1x information and
rejections (0xFF10..0xFF16 information, 0xFF18..0xFF1D rejections, 0xFF1D =
presence detected), 0xFF2x operational-stop causes (0xFF20..0xFF25 limits,
safeguards, enabling switch, human in hazard; 0xFF26 light curtain, 0xFF27
safety mat), 0xFF3x emergency-stop causes (0xFF30 e-stop, 0xFF31 force).
Stop-cause events are emitted on their rising edge only.

Units: mm/s, mm/s^2, N m, N, metres (distance).  Pure Python.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from safety.levels import LevelClassifier, LevelGeometry
from safety.safeguards import Safeguard as S
from safety.safeguards import missing, names

INF = math.inf


class Mode(enum.IntEnum):
    """Operating modes; the integer order is the permissiveness order."""

    M1 = 1
    M2 = 2
    M3 = 3
    M4 = 4


class StopRequest(enum.IntEnum):
    NONE = 0
    OS = 1  # operational (protective) stop, controlled, power kept
    ES = 2  # emergency stop


class EventCode(enum.IntEnum):
    """Manufacturer-specific EMCY codes of the safety PLC."""

    MODE_CHANGED = 0xFF10  # info: active mode changed
    SLOW_DOWN_REQUESTED = 0xFF11  # speed above the (target) mode's limit
    SPEED_UP_REQUESTED = 0xFF12  # speed below the mode's interval
    BACKUP_MODE = 0xFF13  # human closer than the mode allows: stepping down
    VIA_OPERATIONAL_STOP = 0xFF14  # non-consecutive transition through OS
    STOP_RELEASED = 0xFF15  # OS/ES left
    LEVEL_CHANGED = 0xFF16  # info: interaction level changed
    REJECT_NOT_AUTHORISED = 0xFF18
    REJECT_HUMAN_TOO_CLOSE = 0xFF19
    REJECT_SAFEGUARD_MISSING = 0xFF1A
    REJECT_NOT_STANDSTILL = 0xFF1B  # leaving a stop needs standstill
    REJECT_STOP_CAUSE_ACTIVE = 0xFF1C  # leaving an OS while its cause persists
    REJECT_PRESENCE_DETECTED = 0xFF1D  # a presence input the target stops on detects someone
    OS_SPEED_LIMIT = 0xFF20
    OS_ACCELERATION_LIMIT = 0xFF21
    OS_TORQUE_LIMIT = 0xFF22
    OS_SAFEGUARD_LOST = 0xFF23
    OS_ENABLING_RELEASED = 0xFF24
    OS_HUMAN_IN_HAZARD = 0xFF25
    OS_LIGHT_CURTAIN = 0xFF26  # light curtain interrupted in a mode that stops on it
    OS_SAFETY_MAT = 0xFF27  # safety mat occupied in a mode that stops on it
    ES_ESTOP_PRESSED = 0xFF30
    ES_FORCE_LIMIT = 0xFF31


#: presence-sensing input name -> the operational-stop cause it raises
PRESENCE_STOP_CODES: dict[str, EventCode] = {
    "light_curtain": EventCode.OS_LIGHT_CURTAIN,
    "safety_mat": EventCode.OS_SAFETY_MAT,
}
#: the presence-sensing inputs the monitor knows
PRESENCE_INPUTS: frozenset[str] = frozenset(PRESENCE_STOP_CODES)
_PRESENCE_OF_CODE = {code: name for name, code in PRESENCE_STOP_CODES.items()}


def _unknown_presence(names_: frozenset[str]) -> str | None:
    if names_ <= PRESENCE_INPUTS:  # the common case (every scan): all known
        return None
    unknown = sorted(map(repr, names_ - PRESENCE_INPUTS))
    if unknown:
        accepted = ", ".join(sorted(PRESENCE_INPUTS))
        return f"unknown presence input(s) {', '.join(unknown)}; accepted: {accepted}"
    return None


@dataclass(frozen=True)
class Interval:
    lo: float = 0.0
    hi: float = INF

    def __contains__(self, x: float) -> bool:
        return self.lo <= x <= self.hi


@dataclass(frozen=True)
class ModeConfig:
    """Permissive intervals and required safeguards of one mode."""

    speed_mm_s: Interval
    force_n: Interval
    distance_m: Interval
    required_safeguards: int
    acceleration_mm_s2: Interval = Interval()
    torque_nm: Interval = Interval()
    authorised: bool = True
    enabling_switch_required: bool = False
    presence_stops: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        stops = frozenset(self.presence_stops)
        problem = _unknown_presence(stops)
        if problem:
            raise ValueError(f"ModeConfig.presence_stops: {problem}")
        object.__setattr__(self, "presence_stops", stops)


_M1_SET = (
    S.ENABLING_SWITCH
    | S.EMERGENCY_STOP_CIRCUIT
    | S.SPEED_MONITORING
    | S.FORCE_TORQUE_SENSOR
    | S.WARNING_LIGHT
    | S.TRAINED_OPERATOR
)
_M2_SET = _M1_SET | S.SEPARATION_MONITORING | S.LASER_SCANNER | S.FLOOR_MARKING
_M3_SET = (
    (_M2_SET & ~S.ENABLING_SWITCH)
    | S.LIGHT_CURTAIN
    | S.FENCE
    | S.ACOUSTIC_SIGNAL
    | S.ACCESS_AUTHORISATION
)
_M4_SET = _M3_SET | S.INTERLOCKED_DOOR | S.SUPERVISOR_PRESENT

#: the source's KUKA KR6 case study (safeguard sets are ours, see safeguards.py)
DEFAULT_MODES: dict[Mode, ModeConfig] = {
    Mode.M1: ModeConfig(
        Interval(0, 140),
        Interval(0, 10),
        Interval(0.30, 1.10),
        int(_M1_SET),
        enabling_switch_required=True,
    ),
    Mode.M2: ModeConfig(
        Interval(0, 250),
        Interval(0, 50),
        Interval(1.10, 1.50),
        int(_M2_SET),
        presence_stops=frozenset({"safety_mat"}),
    ),
    Mode.M3: ModeConfig(
        Interval(0, 650),
        Interval(0, 150),
        Interval(1.50, 2.00),
        int(_M3_SET),
        presence_stops=frozenset({"light_curtain", "safety_mat"}),
    ),
    Mode.M4: ModeConfig(
        Interval(0, INF),
        Interval(0, INF),
        Interval(2.00, INF),
        int(_M4_SET),
        authorised=False,
        presence_stops=frozenset({"light_curtain", "safety_mat"}),
    ),
}


@dataclass(frozen=True)
class MonitorInputs:
    arm_speed_mm_s: float
    human_distance_m: float
    safeguards_installed: int
    acceleration_mm_s2: float = 0.0
    torque_nm: float = 0.0
    force_n: float = 0.0
    estop_pressed: bool = False
    enabling_switch_held: bool = False
    mode_request: Mode | None = None
    presence: frozenset[str] = frozenset()  # presence inputs detecting someone (PRESENCE_INPUTS)


@dataclass(frozen=True)
class Event:
    code: EventCode
    reason: str

    @property
    def name(self) -> str:
        return self.code.name


@dataclass(frozen=True)
class MonitorOutputs:
    active_mode: Mode
    stop_request: StopRequest
    speed_limit_mm_s: float
    force_limit_n: float
    interaction_level: int
    pending_mode: Mode | None = None
    events: tuple[Event, ...] = field(default_factory=tuple)

    def codes(self) -> list[EventCode]:
        return [e.code for e in self.events]


class SafetyMonitor:
    """Pure mode state machine: ``step(MonitorInputs) -> MonitorOutputs``, no I/O, no clock."""

    def __init__(
        self,
        modes: dict[Mode, ModeConfig] | None = None,
        mode: Mode = Mode.M1,
        geometry: LevelGeometry = LevelGeometry(),
        speed_overshoot: float = 0.10,
        standstill_mm_s: float = 1.0,
    ):
        self.modes = dict(DEFAULT_MODES if modes is None else modes)
        self.mode = Mode(mode)
        self.stop = StopRequest.NONE
        self.pending: Mode | None = None
        self.speed_overshoot = speed_overshoot
        self.standstill_mm_s = standstill_mm_s
        self._levels = LevelClassifier(geometry)
        self._es_active: set[EventCode] = set()  # ES causes seen at the previous step
        self._os_active: set[EventCode] = set()  # OS causes seen at the previous step
        self._os_latched: set[EventCode] = set()  # OS causes since the stop began

    # -- checks -------------------------------------------------------------
    def _entry_rejection(self, target: Mode, u: MonitorInputs) -> Event | None:
        """Why ``target`` may not be entered now (None = it may)."""
        cfg = self.modes[target]
        if not cfg.authorised:
            return Event(EventCode.REJECT_NOT_AUTHORISED, f"{target.name} is not authorised")
        if u.human_distance_m < cfg.distance_m.lo:
            return Event(
                EventCode.REJECT_HUMAN_TOO_CLOSE,
                f"human at {u.human_distance_m:.2f} m, {target.name} needs >= "
                f"{cfg.distance_m.lo:.2f} m",
            )
        seen = cfg.presence_stops & frozenset(u.presence)
        if seen:
            return Event(
                EventCode.REJECT_PRESENCE_DETECTED,
                f"{', '.join(sorted(seen))} detecting someone, {target.name} stops on it",
            )
        gap = missing(u.safeguards_installed, cfg.required_safeguards)
        if gap:
            return Event(
                EventCode.REJECT_SAFEGUARD_MISSING,
                f"{target.name} misses {', '.join(names(gap))} (0x{gap:05X})",
            )
        return None

    def _backup(self, distance_m: float) -> Mode | None:
        """Most permissive authorised mode, not above the active one, the human distance allows."""
        for m in sorted(self.modes, reverse=True):
            cfg = self.modes[m]
            if m <= self.mode and cfg.authorised and distance_m >= cfg.distance_m.lo:
                return m
        return None

    def _stop_faults(self, u: MonitorInputs, mode: Mode | None = None) -> dict[EventCode, str]:
        """Operational-stop causes active in ``mode`` (default: the current mode)."""
        mode = self.mode if mode is None else mode
        cfg = self.modes[mode]
        f: dict[EventCode, str] = {}
        if u.arm_speed_mm_s > cfg.speed_mm_s.hi * (1.0 + self.speed_overshoot):
            f[EventCode.OS_SPEED_LIMIT] = (
                f"{u.arm_speed_mm_s:.0f} mm/s > {cfg.speed_mm_s.hi:.0f} mm/s + "
                f"{self.speed_overshoot:.0%}"
            )
        if u.acceleration_mm_s2 not in cfg.acceleration_mm_s2:
            f[EventCode.OS_ACCELERATION_LIMIT] = (
                f"{u.acceleration_mm_s2:.0f} mm/s^2 outside {cfg.acceleration_mm_s2}"
            )
        if u.torque_nm not in cfg.torque_nm:
            f[EventCode.OS_TORQUE_LIMIT] = f"{u.torque_nm:.1f} N m outside {cfg.torque_nm}"
        gap = missing(u.safeguards_installed, cfg.required_safeguards)
        if gap:
            f[EventCode.OS_SAFEGUARD_LOST] = f"{mode.name} lost {', '.join(names(gap))}"
        if cfg.enabling_switch_required and not u.enabling_switch_held:
            f[EventCode.OS_ENABLING_RELEASED] = f"enabling switch released in {mode.name}"
        if self._backup(u.human_distance_m) is None:
            f[EventCode.OS_HUMAN_IN_HAZARD] = (
                f"human at {u.human_distance_m:.2f} m, closer than every mode allows"
            )
        for name in sorted(cfg.presence_stops & frozenset(u.presence)):
            f[PRESENCE_STOP_CODES[name]] = f"{name} detecting someone in {mode.name}"
        return f

    def _persisting(self, u: MonitorInputs, target: Mode) -> dict[EventCode, str]:
        """The stop causes that block leaving an OS into ``target``: those that would hold
        in ``target`` itself (a released enabling switch does not block M2, mats do not
        block M1)."""
        return self._stop_faults(u, target)

    # -- step ---------------------------------------------------------------
    def step(self, u: MonitorInputs) -> MonitorOutputs:
        problem = _unknown_presence(frozenset(u.presence))
        if problem:  # before anything changes
            raise ValueError(f"MonitorInputs.presence: {problem}")
        ev: list[Event] = []
        old_level = self._levels.level
        level = self._levels.update(u.human_distance_m)
        if old_level is not None and level != old_level:
            ev.append(Event(EventCode.LEVEL_CHANGED, f"L{old_level} -> L{level}"))
        standstill = abs(u.arm_speed_mm_s) <= self.standstill_mm_s
        request = None if u.mode_request is None else Mode(u.mode_request)

        # 1. emergency stop causes
        es: dict[EventCode, str] = {}
        if u.estop_pressed:
            es[EventCode.ES_ESTOP_PRESSED] = "emergency stop pressed"
        force_max = self.modes[self.mode].force_n.hi
        if u.force_n > force_max:
            es[EventCode.ES_FORCE_LIMIT] = (
                f"{u.force_n:.1f} N > {force_max:.1f} N in {self.mode.name}"
            )
        if es:
            self._raise(es, ev, es=True)
            self.stop, self.pending = StopRequest.ES, None
            return self._out(level, ev)
        self._raise({}, ev, es=True)
        if self.stop == StopRequest.ES:
            if request is not None:
                self._leave_stop(request, u, standstill, ev)
            return self._out(level, ev)

        # 2. operational stop causes, back-up mode on human approach
        faults = self._stop_faults(u)
        self._raise(faults, ev)
        cfg = self.modes[self.mode]
        if u.human_distance_m < cfg.distance_m.lo and EventCode.OS_HUMAN_IN_HAZARD not in faults:
            target = self._backup(u.human_distance_m)
            if target is not None and (self.pending is None or self.pending > target):
                self.pending = target
                ev.append(
                    Event(
                        EventCode.BACKUP_MODE,
                        f"human at {u.human_distance_m:.2f} m: {self.mode.name} -> {target.name}",
                    )
                )
                if self.mode - target > 1:
                    self.stop = StopRequest.OS
                    ev.append(
                        Event(
                            EventCode.VIA_OPERATIONAL_STOP,
                            f"{self.mode.name} -> {target.name} skips a level",
                        )
                    )
        if faults:
            self.stop = StopRequest.OS
        if self.stop == StopRequest.OS:
            self._os_latched |= set(faults)
            hold_to_run = self._os_latched <= {EventCode.OS_ENABLING_RELEASED}
            presence_tripped = any(c in _PRESENCE_OF_CODE for c in self._os_latched)
            if request is not None:
                persisting = self._persisting(u, request) if faults else {}
                if persisting:
                    ev.append(
                        Event(
                            EventCode.REJECT_STOP_CAUSE_ACTIVE,
                            "operational stop cause active: " + "; ".join(persisting.values()),
                        )
                    )
                else:
                    self._leave_stop(request, u, standstill, ev)
            elif not faults and (
                hold_to_run or (self.pending is not None and not presence_tripped)
            ):
                self._leave_stop(self.pending or self.mode, u, standstill, ev)
            return self._out(level, ev)

        # 3. running: mode requests
        if request is not None and request != self.mode and request != self.pending:
            rejection = self._entry_rejection(request, u)
            if rejection is not None:
                ev.append(rejection)
            elif abs(request - self.mode) > 1:
                self.stop, self.pending = StopRequest.OS, request
                ev.append(
                    Event(
                        EventCode.VIA_OPERATIONAL_STOP,
                        f"{self.mode.name} -> {request.name} skips a level",
                    )
                )
                return self._out(level, ev)
            elif request > self.mode:
                self._switch(request, ev)
            else:
                self.pending = request
        elif (
            request == self.mode
            and self.pending is not None
            and u.human_distance_m >= cfg.distance_m.lo
        ):
            self.pending = None  # step-down cancelled by re-requesting the active mode

        # 4. step-down in progress: slow first, switch when within the target's interval
        if self.pending is not None and self.pending < self.mode:
            tgt = self.modes[self.pending]
            if u.arm_speed_mm_s in tgt.speed_mm_s:
                self._switch(self.pending, ev)
            else:
                ev.append(
                    Event(
                        EventCode.SLOW_DOWN_REQUESTED,
                        f"{u.arm_speed_mm_s:.0f} mm/s > {tgt.speed_mm_s.hi:.0f} mm/s of "
                        f"{self.pending.name}",
                    )
                )
        else:
            spd = self.modes[self.mode].speed_mm_s
            if u.arm_speed_mm_s > spd.hi:
                ev.append(
                    Event(
                        EventCode.SLOW_DOWN_REQUESTED,
                        f"{u.arm_speed_mm_s:.0f} mm/s > {spd.hi:.0f} mm/s",
                    )
                )
            elif u.arm_speed_mm_s < spd.lo:
                ev.append(
                    Event(
                        EventCode.SPEED_UP_REQUESTED,
                        f"{u.arm_speed_mm_s:.0f} mm/s < {spd.lo:.0f} mm/s",
                    )
                )
        return self._out(level, ev)

    # -- helpers ------------------------------------------------------------
    def _raise(self, causes: dict[EventCode, str], ev: list[Event], es: bool = False) -> None:
        """Emit the causes not active at the previous step (rising edges), remember the rest."""
        active = self._es_active if es else self._os_active
        ev.extend(Event(code, reason) for code, reason in causes.items() if code not in active)
        active.clear()
        active.update(causes)

    def _switch(self, target: Mode, ev: list[Event]) -> None:
        ev.append(Event(EventCode.MODE_CHANGED, f"{self.mode.name} -> {target.name}"))
        self.mode, self.pending = target, None

    def _leave_stop(
        self, target: Mode, u: MonitorInputs, standstill: bool, ev: list[Event]
    ) -> None:
        if not standstill:
            ev.append(
                Event(
                    EventCode.REJECT_NOT_STANDSTILL,
                    f"{u.arm_speed_mm_s:.0f} mm/s, standstill needed",
                )
            )
            return
        rejection = self._entry_rejection(target, u)
        if rejection is not None:
            ev.append(rejection)
            self.pending = None
            return
        was = self.stop
        if target != self.mode:
            self._switch(target, ev)
        self.stop, self.pending = StopRequest.NONE, None
        self._os_latched.clear()
        ev.append(Event(EventCode.STOP_RELEASED, f"{was.name} released in {self.mode.name}"))

    def _out(self, level: int, ev: list[Event]) -> MonitorOutputs:
        cfg = self.modes[self.mode]
        speed, force = cfg.speed_mm_s.hi, cfg.force_n.hi
        if self.stop != StopRequest.NONE:
            speed = 0.0
        elif self.pending is not None:
            speed = min(speed, self.modes[self.pending].speed_mm_s.hi)
            force = min(force, self.modes[self.pending].force_n.hi)
        return MonitorOutputs(self.mode, self.stop, speed, force, level, self.pending, tuple(ev))
