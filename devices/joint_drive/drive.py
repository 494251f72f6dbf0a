"""Virtual rotary joint drive: CiA 402 servo drive in cyclic synchronous torque (issue 18).

One node per joint of the two-link manipulator (default node IDs 8 and 9). Objects,
units and the statusword bits: ``hil.protocols.joint_drive_od`` (the EDS says the
same).

The torque loop is ideal within the cycle: at each SYNC the drive first brings its
mechanics up to the SYNC instant with the torque it applied since the previous one,
latches the encoder (0x6064, and 0x606C from the count difference over the SYNC
period), then takes the new target torque 0x6071 (synchronous RPDO 1) and applies
clamp(target, +-0x6072) exactly until the next SYNC. Statusword bit 11 is set while
that clamp acts, bit 12 in operation enabled in cst. So a torque computed from the
TPDOs of SYNC k acts from SYNC k+1: the one cycle of transport delay of any cyclic
synchronous mode.

The mechanics behind the drive are a :class:`Mechanics` (``advance_to``,
``joint_state``): standalone, a rigid rotor of ``rotor_inertia_kgm2`` without
gravity (:class:`Rotor`); in the ``two_link_arm`` world, one joint of the arm, which
both drives advance (``hil.worlds.two_link_arm``). A controlword or an SDO write
that changes the torque first brings the mechanics up to the present, so in real time
the old torque acted until the frame arrived.

The power stage is on in operation enabled only; otherwise the torque is 0 and the
joint's holding brake is engaged (the mechanics hold the joint still). Quick stop
and fault reaction: torque off and brake at once (no speed loop to ramp with).
The cell's safety (``devices.safe_motion``, the same function as on the BLDC drives
and stepper cards; objects in the OD module): commissioned with ``safety_plc_node``,
the drive takes the PLC's command SRDO; the active mode selects the safe torque limit
0x2314 (cell parameter ``safe_torque_nm``, M1..M4), which clamps the target together
with 0x6072 and sets bit 11 (EMCY 0xFF05 when the safety limit starts to clamp); ES is
the quick stop, OS holds the joint on its brake with the power stage on.
"""

from __future__ import annotations

import math

from devices.canopen.node import CanopenDevice
from devices.canopen.objects import one_of
from devices.cia402 import Cia402Axis, Reaction
from devices.safe_motion import SAFETY_PLC_NODE_PARAM, NotCommissioned, SafeMotion, SafeMotionDrive
from hil.clock import DeviceClock
from hil.params import Param, check_params
from hil.protocols import cia402 as p
from hil.protocols import joint_drive_od as od
from hil.protocols import safe_motion as sm
from hil.protocols.cia301 import ErrorRegisterBit
from hil.protocols.cia402 import State
from hil.protocols.safe_motion import Stop
from hil.protocols.cia402 import Statusword as SW

_CST = int(p.Mode.CYCLIC_SYNC_TORQUE)
_FOLLOWS, _LIMIT = int(SW.SET_POINT_ACKNOWLEDGE), int(SW.INTERNAL_LIMIT_ACTIVE)
_TWO_PI = 2.0 * math.pi
_COUNTS_PER_REV = od.COUNTS_PER_REV
# enum members read once: a class attribute read of an Enum member costs about 0.4 us
_OPERATION_ENABLED, _NO_STOP = State.OPERATION_ENABLED, Stop.NONE
# the dictionary keys of the per-SYNC work, built once
_POSITION = (p.POSITION_ACTUAL, 0)
_VELOCITY = (p.VELOCITY_ACTUAL, 0)
_TARGET = (p.TARGET_TORQUE, 0)
_MAX = (p.MAX_TORQUE, 0)
_ACTUAL = (p.TORQUE_ACTUAL, 0)
_MODE = (p.MODES_OF_OPERATION, 0)
_STATUSWORD = (p.STATUSWORD, 0)
_TOOL_RADIUS = (od.SAFE_MOTION_CONFIG, 1)


class Mechanics:
    """What a joint drive drives: ``advance_to(now_us)`` integrates up to ``now_us`` with
    each drive's ``applied_torque_nm`` held (joints whose drive has ``brake_engaged``
    stand still), ``joint_state(joint)`` is (angle rad, velocity rad/s)."""

    def advance_to(self, now_us: int) -> None:
        raise NotImplementedError

    def joint_state(self, joint: int) -> tuple[float, float]:
        raise NotImplementedError


class Rotor(Mechanics):
    """A rigid rotor without gravity or friction (the drive on a test bench), exact under
    a held torque."""

    def __init__(self, drive: "JointDrive", inertia_kgm2: float, angle_rad: float, now_us: int):
        self.drive = drive
        self.inertia_kgm2 = inertia_kgm2
        self.angle_rad = angle_rad
        self.velocity_rad_s = 0.0
        self._us = now_us

    def advance_to(self, now_us: int) -> None:
        if now_us <= self._us:
            return
        dt = (now_us - self._us) * 1e-6
        self._us = now_us
        if self.drive.brake_engaged:
            self.velocity_rad_s = 0.0
            return
        a = self.drive.applied_torque_nm / self.inertia_kgm2
        self.angle_rad = self.angle_rad + self.velocity_rad_s * dt + 0.5 * a * dt * dt
        self.velocity_rad_s = self.velocity_rad_s + a * dt

    def joint_state(self, joint: int) -> tuple[float, float]:
        return self.angle_rad, self.velocity_rad_s


class JointDrive(SafeMotionDrive, Cia402Axis, CanopenDevice):
    kind = "joint_drive"
    protocol = "CANopen CiA 402 (rotary joint drive, cst)"
    DEFAULT_NODE_IDS = (8, 9)  # joint 1 (shoulder), joint 2 (elbow)

    #: the cell parameters (``[[device]]`` keys); also the constructor's keyword arguments
    PARAMS = {
        "rated_torque_nm": Param(
            float,
            od.DEFAULT_RATED_TORQUE_MNM / 1000,
            1.0,
            1000.0,
            unit="N*m",
            doc="0x6076: the unit of 0x6071/0x6072/0x6077 is a per mille of it",
        ),
        "max_torque_nm": Param(
            float,
            0.0,
            0.0,
            unit="N*m",
            doc="the drive's commissioned torque limit 0x6072 at power-on, rounded to "
            "per mille of the rating (0: the EDS default, 3000 per mille)",
        ),
        "rotor_inertia_kgm2": Param(
            float,
            1.0,
            0.0,
            low_open=True,
            unit="kg*m^2",
            doc="the load without a world: a rigid rotor",
        ),
        "start_angle_rad": Param(float, 0.0, unit="rad", doc="the rotor's angle without a world"),
        "safety_plc_node": SAFETY_PLC_NODE_PARAM,
        "safe_torque_nm": Param(
            list,
            [0.0, 0.0, 0.0, 0.0],
            length=4,
            item=Param(float, 0.0, 0.0, unit="N*m"),
            doc="0x2314: the torque limit in safety modes M1..M4 (0: none), rounded to "
            "per mille of the rating",
        ),
        "tool_radius_mm": Param(
            float,
            od.DEFAULT_TOOL_RADIUS_MM,
            0.0,
            unit="mm",
            doc="0x2312:1: mm of tool travel per rad (the safe speed is |velocity| x radius)",
        ),
    }

    def __init__(
        self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None, **params
    ):
        """``params``: :attr:`PARAMS` (a bad one raises a ValueError naming it)."""
        params = check_params(self.PARAMS, params)
        super().__init__(node_id, clock, serial_number)
        self.rated_torque_mnm = round(params["rated_torque_nm"] * 1000)
        limit = params["max_torque_nm"]
        self.max_torque_per_mille = (
            max(1, round(limit * 1e6 / self.rated_torque_mnm))
            if limit
            else od.DEFAULT_MAX_TORQUE_PER_MILLE
        )
        self.mechanics: Mechanics = Rotor(
            self, params["rotor_inertia_kgm2"], params["start_angle_rad"], clock.now_us
        )
        self.joint = 0
        self.safe_torque_per_mille = [
            max(1, round(nm * 1e6 / self.rated_torque_mnm)) if nm else od.NO_TORQUE_LIMIT
            for nm in params["safe_torque_nm"]
        ]
        self.tool_radius_mm = params["tool_radius_mm"]
        self.safety = NotCommissioned()  # until the SRDO engine exists
        self._status_state = self._status_stop = None  # _refresh_status's last inputs
        self._status_base = 0
        self.firmware_reset()
        self._install_profile_rules()
        self.safety = SafeMotion(self, params["safety_plc_node"])

    def couple(self, mechanics: Mechanics, joint: int) -> None:
        """A world puts the drive on one joint of its mechanics (the encoder is absolute:
        it reads the joint's angle at once)."""
        self.mechanics, self.joint = mechanics, joint
        self._last_sync_us = None
        self._last_sync_counts = self._counts()
        self._sample(self._last_sync_counts, 0)

    # --- firmware state -----------------------------------------------------------
    def firmware_reset(self) -> None:
        """Power-on state of the firmware; the joint stays where it is."""
        self.store.set(p.MOTOR_RATED_TORQUE, 0, self.rated_torque_mnm)
        self.store.set(p.MAX_TORQUE, 0, self.max_torque_per_mille)
        for mode, limit in enumerate(self.safe_torque_per_mille, start=1):
            self.store.set(od.SAFE_TORQUE_LIMIT, mode, limit)
        self.store.set(od.SAFE_MOTION_CONFIG, 1, self.tool_radius_mm)
        self.reset_axis()
        self.power_on = False
        self.safety_hold = False  # OS: the brake holds, the power stage stays on
        self.safety_clamping = False
        self.applied_torque_nm = 0.0
        self.applied_per_mille = 0
        self.limit_active = False
        self._last_sync_us: int | None = None
        self._last_sync_counts = self._counts()
        self._sample(self._last_sync_counts, 0)
        self._refresh_status()
        if isinstance(self.safety, SafeMotion):  # the new state machine must know the stop
            self.apply_safety(self.safety.stop, self.safety.limit_mm_s)

    @property
    def brake_engaged(self) -> bool:
        return not self.power_on or self.safety_hold

    @property
    def mode(self) -> int:
        return self.store.get(p.MODES_OF_OPERATION)

    # --- device hooks ---------------------------------------------------------------
    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: every tick while the power stage is on; off, the brake holds the joint
        and nothing is due (``step`` over the gap is one call: the mechanics hold still)."""
        return now_us if self.power_on else None

    def step(self, now_us: int) -> None:
        self.mechanics.advance_to(now_us)

    def on_sync_latched(self) -> None:
        now = self.clock.now_us
        mechanics = self.mechanics
        mechanics.advance_to(now)  # with the torque of the cycle that ends now
        angle, _ = mechanics.joint_state(self.joint)
        counts = math.floor(angle / _TWO_PI * _COUNTS_PER_REV + 0.5)  # as _counts
        last_us = self._last_sync_us
        if last_us is None or now <= last_us:
            velocity = 0
        else:
            velocity = round((counts - self._last_sync_counts) * 1e6 / (now - last_us))
        self._last_sync_us, self._last_sync_counts = now, counts
        values = self.store.values  # _sample, written out
        values[_POSITION] = counts
        values[_VELOCITY] = velocity
        self.safety.report(abs(velocity) / _COUNTS_PER_REV * _TWO_PI * values[_TOOL_RADIUS])
        self._apply_torque()  # the target latched at this SYNC acts until the next one

    def world_state(self) -> dict[str, float]:
        angle, velocity = self.mechanics.joint_state(self.joint)
        return {
            "angle_rad": angle,
            "velocity_rad_s": velocity,
            "torque_nm": self.applied_torque_nm,
        }

    # --- measurements ---------------------------------------------------------------
    def _counts(self) -> int:
        angle, _ = self.mechanics.joint_state(self.joint)
        return math.floor(angle / _TWO_PI * od.COUNTS_PER_REV + 0.5)

    def _sample(self, counts: int, velocity: int) -> None:
        values = self.store.values  # per SYNC: the per-cycle form of store.set
        values[(p.POSITION_ACTUAL, 0)] = counts
        values[(p.VELOCITY_ACTUAL, 0)] = velocity

    def _apply_torque(self) -> None:
        """The clamped target torque (0 with the power stage off, in no mode or held)."""
        values = self.store.values
        safety_clamps = False
        cst = values[_MODE] == _CST
        if self.power_on and cst and not self.safety_hold:
            target = values[_TARGET]
            limit = values[_MAX]
            safe = self.safe_torque_limit() if self.safety.commissioned else None
            if safe is not None and safe < limit:
                limit = safe
                safety_clamps = abs(target) > safe
            clamps = self.limit_active = abs(target) > limit
            # clamp(target, +-limit) on integers, limit >= 0
            per_mille = (limit if target > 0 else -limit) if clamps else target
        else:
            self.limit_active = False
            per_mille = 0
        if safety_clamps != self.safety_clamping:
            self._set_safety_clamping(safety_clamps)
        self.applied_per_mille = per_mille
        self.applied_torque_nm = per_mille * self.rated_torque_mnm * 1e-6
        values[_ACTUAL] = per_mille
        self._refresh_status(cst)

    # --- safety (devices.safe_motion) -----------------------------------------------
    def safe_torque_limit(self) -> int | None:
        """0x2314 of the command's active mode (per mille; None: no limit). A mode
        outside M1..M4 takes the lowest limit configured (the safe side)."""
        if not self.safety.commissioned:
            return None
        mode = self.store.get(sm.SAFETY_COMMAND, 1)
        table = [self.store.get(od.SAFE_TORQUE_LIMIT, m) for m in (1, 2, 3, 4)]
        limit = table[mode - 1] if 1 <= mode <= 4 else min(table)
        return None if limit == od.NO_TORQUE_LIMIT else limit

    def _set_safety_clamping(self, clamping: bool) -> None:
        """EMCY 0xFF05 when the safety limit starts clamping; the error clears when it ends."""
        if clamping == self.safety_clamping:
            return
        self.safety_clamping = clamping
        if clamping:
            limit = self.safe_torque_limit() or 0
            self.emcy(
                od.SAFE_TORQUE_LIMIT_EMCY,
                ErrorRegisterBit.DEVICE_PROFILE,
                limit.to_bytes(2, "little"),
            )
        else:
            self.clear_errors((od.SAFE_TORQUE_LIMIT_EMCY,))

    def apply_safety(self, stop: Stop, limit_mm_s: float | None) -> None:
        """The safety function's demand: ES quick stop, OS hold on the brake. The speed
        limit is the PLC's to monitor (no speed loop in cst)."""
        self.mechanics.advance_to(self.clock.now_us)
        self.drive.enable_inhibited = stop == Stop.ES
        if stop == Stop.ES:
            self.safety_hold = False
            self._react(self.force_quick_stop())
        hold = stop == Stop.OS
        if hold != self.safety_hold:
            self.safety_hold = hold
            if hold:
                self.applied_torque_nm = 0.0
                self.applied_per_mille = 0
                self.limit_active = False
                self.store.values[(p.TORQUE_ACTUAL, 0)] = 0
        self._refresh_status()

    def _tool_radius(self) -> float:
        return self.store.get(od.SAFE_MOTION_CONFIG, 1)

    def _refresh_status(self, cst: bool | None = None) -> None:
        """The statusword; ``cst``: the mode test already made by the caller. Per SYNC:
        the base bits (``base_statusword``, whose table lookup hashes the state, a Python
        call of the enum) are asked again only when the state or the stop changed;
        ``_refresh_status_reference`` is the form that asks every time."""
        values = self.store.values
        state, stop = self.drive.state, self.safety.stop
        if state is not self._status_state or stop is not self._status_stop:
            self._status_state, self._status_stop = state, stop
            self._status_base = self.base_statusword(False, stop != _NO_STOP)  # no power alarm
        sw = self._status_base
        if cst is None:
            cst = values[_MODE] == _CST
        if cst and state is _OPERATION_ENABLED:
            sw |= _FOLLOWS
            if self.limit_active:
                sw |= _LIMIT
        values[_STATUSWORD] = sw

    def _refresh_status_reference(self, cst: bool | None = None) -> None:
        """The statusword as ``_refresh_status`` writes it, the base bits asked every time
        (``tests/test_joint_drive.py`` holds the two equal)."""
        values = self.store.values
        sw = self.base_statusword(False, self.safety.stop != _NO_STOP)  # no power alarm
        if cst is None:
            cst = values[_MODE] == _CST
        if cst and self.drive.state is _OPERATION_ENABLED:
            sw |= _FOLLOWS
            if self.limit_active:
                sw |= _LIMIT
        values[_STATUSWORD] = sw

    # --- state machine ----------------------------------------------------------------
    def _on_controlword(self, cw: int) -> None:
        self.mechanics.advance_to(self.clock.now_us)
        self._react(self.apply_controlword(cw))
        self._refresh_status()

    def _react(self, reaction: Reaction) -> None:
        if reaction is Reaction.ENABLED:
            self.power_on = True  # the torque starts with the next SYNC's target
        elif reaction is not Reaction.NONE:
            self._power_off()
            if reaction is not Reaction.DISABLE:
                self.drive.motion_stopped()  # the brake holds at once: the "ramp" ended

    def _power_off(self) -> None:
        self.power_on = False
        self.applied_torque_nm = 0.0
        self.applied_per_mille = 0
        self.limit_active = False
        self.store.values[(p.TORQUE_ACTUAL, 0)] = 0

    def on_fault_reset(self) -> None:
        self.emcy_reset()

    # --- dictionary rules ---------------------------------------------------------------
    def _on_mode(self, mode: int) -> None:
        self.mechanics.advance_to(self.clock.now_us)
        self.store.set(p.MODES_DISPLAY, 0, mode)
        if mode != _CST and self.power_on:
            self.applied_torque_nm = 0.0
            self.applied_per_mille = 0
            self.limit_active = False
            self.store.values[(p.TORQUE_ACTUAL, 0)] = 0
        self._refresh_status()

    def _install_profile_rules(self) -> None:
        store = self.store
        store.on_write(p.CONTROLWORD, 0, self._on_controlword)
        store.validate(p.MODES_OF_OPERATION, 0, one_of(od.MODES, "modes of operation"))
        store.on_write(p.MODES_OF_OPERATION, 0, self._on_mode)
        self.install_option_rules()
