"""Virtual robot TCP axis pair: one CiA 402 multi-axis node (kind ``robot_axes``, node 7).

An industrial robot's open external interface (the robot controller runs at
250 Hz, cycle 4000 us) as a CANopen node: axis 0 the tool-centre-point feed
axis in cyclic synchronous velocity, axis 1 the perpendicular axis in cyclic
synchronous position (objects and units: ``hil.protocols.robot_axes_od``).

Feed axis: the reference v_r is the target velocity 0x60FF (um/s, clamped to
0x607F) while the axis is in operation enabled in csv, else 0 (the robot's
controller holds the path); the TCP velocity answers it through G_v
(:class:`devices.robot_axes.tcp.TcpAxes`, sub-stepped at 8 kHz). A new target
latched at a SYNC acts from that SYNC (the old one held until then). Quick stop
and fault reactions with a ramp bring v_r down at 0x6085; the ramp ends when the
TCP velocity is below 1 um/s. 0x606C is the TCP velocity at the SYNC plus the
robot's velocity measurement noise (``velocity_noise_um_s``, seeded), 0x6064
the feed position.

Perpendicular axis: in csp (operation enabled) the commanded position goes to
each SYNC's target 0x607A within that cycle, at most 0x607F times the time since
the previous SYNC (else bit 13, following error); the deflection of the tool
under load is the world's (``hil.worlds.machining``), not in 0x6064.

0x1006 is informative (the robot interpolates on its own clock); statusword bit
12 says the axis follows its cyclic target, bit 11 that 0x60FF is clamped.
"""

from __future__ import annotations

import numpy as np

from devices.canopen.node import CanopenDevice
from devices.canopen.objects import one_of
from devices.cia402 import Cia402Axis, Reaction
from devices.robot_axes.tcp import TcpAxes
from hil.clock import DeviceClock
from hil.params import SEED, Param, check_params
from hil.protocols import cia402 as p
from hil.protocols import robot_axes_od as od
from hil.protocols.cia402 import State
from hil.protocols.cia402 import Statusword as SW

_FOLLOWS, _LIMIT, _FOLLOWING_ERROR = (
    int(SW.SET_POINT_ACKNOWLEDGE),
    int(SW.INTERNAL_LIMIT_ACTIVE),
    int(SW.FOLLOWING_ERROR),
)
_TARGET_REACHED = int(SW.TARGET_REACHED)
STANDSTILL_MM_S = 1e-3


class RobotAxis(Cia402Axis):
    """One axis's CiA 402 bookkeeping (state machine, option codes, error code)."""

    def __init__(self, robot: "RobotAxes", n: int):
        self.robot, self.n = robot, n
        self.store = robot.store
        self.axis_offset = p.axis_index(0x6000, n) - 0x6000
        self.mode = int(od.AXIS_MODES[n])
        self.reset()

    def reset(self) -> None:
        self.reset_axis()
        self.limit = False
        self.following_error = False
        self.ramping = False

    @property
    def running(self) -> bool:
        """Operation enabled in the axis's cyclic mode."""
        return self.drive.enabled and self.get(p.MODES_OF_OPERATION) == self.mode

    def on_fault_reset(self) -> None:
        if not any(a.fault_code for a in self.robot.axes):
            self.robot.emcy_reset()

    def statusword(self) -> int:
        sw = self.base_statusword(power_alarm=False, safety_stop=False)
        if self.running:
            sw |= _FOLLOWS
            if self.limit:
                sw |= _LIMIT
            if self.following_error:
                sw |= _FOLLOWING_ERROR
        elif self.drive.state is not State.OPERATION_ENABLED and not self.ramping:
            sw |= _TARGET_REACHED
        return sw


class RobotAxes(CanopenDevice):
    """The TCP axis pair as a CANopen node."""

    kind = "robot_axes"
    protocol = "CANopen CiA 402 (robot TCP axes: csv feed, csp perpendicular)"
    DEFAULT_NODE_IDS = (od.DEFAULT_NODE_ID,)

    PARAMS = {
        "velocity_noise_um_s": Param(
            float, 50.0, 0.0, 10_000.0, unit="um/s", doc="RMS noise of 0x606C (TCP velocity)"
        ),
        "start_feed_mm": Param(float, 0.0, unit="mm", doc="feed position at power-on"),
        "start_normal_mm": Param(float, 0.0, unit="mm", doc="perpendicular position at power-on"),
        "seed": SEED,
    }

    def __init__(
        self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None, **params
    ):
        """``params``: :attr:`PARAMS` (a bad one raises a ValueError naming it)."""
        params = check_params(self.PARAMS, params)
        super().__init__(node_id, clock, serial_number)
        self.noise_mm_s = params["velocity_noise_um_s"] * 1e-3
        self.rng = np.random.default_rng(params["seed"])
        self.tcp = TcpAxes(clock.now_us, params["start_feed_mm"], params["start_normal_mm"])
        self.axes = [RobotAxis(self, n) for n in range(od.N_AXES)]
        self._last_sync_us = clock.now_us
        self._sampled_us: int | None = None
        self.normal_target_mm = self.tcp.normal_mm
        self.firmware_reset()
        self._install_rules()

    # --- firmware hooks -----------------------------------------------------------------
    def firmware_reset(self) -> None:
        """Power-on state of the firmware; the robot stays where it is."""
        self.tcp.advance_to(self.clock.now_us)
        for axis in getattr(self, "axes", ()):
            axis.reset()
        self.tcp.reference_mm_s = 0.0
        self.tcp.ramp_mm_s2 = None
        self.normal_target_mm = self.tcp.normal_mm
        self._sampled_us = None
        if hasattr(self, "axes"):
            self._sample(self.clock.now_us)

    def on_sync_latched(self) -> None:
        now = self.clock.now_us
        self.tcp.advance_to(now)
        normal = self.axes[od.NORMAL]
        if normal.running:
            step = self.normal_target_mm - self.tcp.normal_mm
            allowed = normal.get(p.MAX_PROFILE_VELOCITY) * 1e-3 * (now - self._last_sync_us) * 1e-6
            normal.following_error = abs(step) > allowed + 1e-12
            if normal.following_error:
                step = allowed if step > 0 else -allowed
            self.tcp.normal_mm += step
        self._last_sync_us = now

    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: nothing is due while the feed reference is 0 and the feed axis is at
        rest (its G_v state all zero: sub-steps over an idle gap change nothing, bit for
        bit, and the noisy 0x606C is sampled at SYNCs); else every tick."""
        tcp = self.tcp
        at_rest = tcp.reference_mm_s == 0.0 and not any(tcp.feed.state[:3])
        return None if at_rest else now_us

    def step(self, now_us: int) -> None:
        self.tcp.advance_to(now_us)
        feed = self.axes[od.FEED]
        if feed.ramping and self.tcp.reference_mm_s == 0.0:
            if abs(self.tcp.velocity_mm_s) < STANDSTILL_MM_S:
                feed.ramping = False
                self.tcp.ramp_mm_s2 = None
                feed.drive.motion_stopped()
        self._sample(now_us)

    def world_state(self) -> dict[str, float]:
        tcp = self.tcp
        return {
            "feed_mm": tcp.feed_mm,
            "feed_velocity_mm_s": tcp.velocity_mm_s,
            "feed_reference_mm_s": tcp.reference_mm_s,
            "normal_mm": tcp.normal_mm,
        }

    def inject(self, fault: str, **params) -> None:
        if fault == "axis_fault":
            axis = self.axes[int(params.get("axis", 0))]
            code = int(params.get("code", 0x5400))
            self._react(axis, axis.enter_fault(code))
            axis.drive.clear_fault_cause()  # a transient: a fault reset clears it
            self.emcy(code)
            self._sample(self.clock.now_us, force=True)
        else:
            super().inject(fault, **params)

    # --- measurements -------------------------------------------------------------------
    def _sample(self, now_us: int, force: bool = False) -> None:
        values, tcp = self.store.values, self.tcp
        ix = p.axis_index
        if force or self._sampled_us != now_us:
            noise = self.rng.normal(0.0, self.noise_mm_s) if self.noise_mm_s else 0.0
            values[(ix(p.VELOCITY_ACTUAL, od.FEED), 0)] = round((tcp.velocity_mm_s + noise) * 1e3)
            self._sampled_us = now_us
        feed_um = round(tcp.feed_mm * 1e3)
        values[(ix(p.POSITION_ACTUAL, od.FEED), 0)] = feed_um
        values[(ix(p.POSITION_DEMAND, od.FEED), 0)] = feed_um
        normal_um = round(tcp.normal_mm * 1e3)
        values[(ix(p.POSITION_ACTUAL, od.NORMAL), 0)] = normal_um
        values[(ix(p.POSITION_DEMAND, od.NORMAL), 0)] = normal_um
        values[(ix(p.VELOCITY_ACTUAL, od.NORMAL), 0)] = 0
        for axis in self.axes:
            values[(ix(p.STATUSWORD, axis.n), 0)] = axis.statusword()

    # --- commands -----------------------------------------------------------------------
    def _feed_reference(self) -> None:
        """v_r from 0x60FF while the feed axis runs csv (clamped to 0x607F), else 0."""
        feed, tcp = self.axes[od.FEED], self.tcp
        if feed.ramping:
            return
        if not feed.running:
            tcp.reference_mm_s = 0.0
            feed.limit = False
            return
        v_max = feed.get(p.MAX_PROFILE_VELOCITY)
        target = feed.get(p.TARGET_VELOCITY)
        clamped = max(-v_max, min(v_max, target))
        feed.limit = clamped != target
        tcp.reference_mm_s = clamped * 1e-3

    def _react(self, axis: RobotAxis, reaction: Reaction) -> None:
        if axis.n == od.FEED and reaction in (Reaction.SLOW_DOWN_RAMP, Reaction.QUICK_STOP_RAMP):
            axis.ramping = True
            self.tcp.ramp_mm_s2 = axis.get(p.QUICK_STOP_DECELERATION) * 1e-3
        elif axis.n == od.FEED and reaction is Reaction.ENABLED:
            axis.ramping = False
            self.tcp.ramp_mm_s2 = None
        elif axis.n != od.FEED and reaction in (Reaction.SLOW_DOWN_RAMP, Reaction.QUICK_STOP_RAMP):
            axis.drive.motion_stopped()  # the perpendicular axis holds where it is
        if axis.n == od.NORMAL and reaction is Reaction.ENABLED:
            self.normal_target_mm = self.tcp.normal_mm  # bumpless: hold until a target comes
            self.store.set(
                p.axis_index(p.TARGET_POSITION, od.NORMAL), 0, round(self.tcp.normal_mm * 1e3)
            )
        self._feed_reference()

    def _install_rules(self) -> None:
        store = self.store
        for axis in self.axes:
            off = axis.axis_offset

            def on_controlword(value: int, axis=axis) -> None:
                self.tcp.advance_to(self.clock.now_us)
                self._react(axis, axis.apply_controlword(value))
                self._sample(self.clock.now_us)

            def on_mode(value: int, axis=axis) -> None:
                self.tcp.advance_to(self.clock.now_us)
                axis.set(p.MODES_DISPLAY, 0, value)
                self._feed_reference()
                self._sample(self.clock.now_us)

            store.on_write(p.CONTROLWORD + off, 0, on_controlword)
            store.validate(
                p.MODES_OF_OPERATION + off, 0, one_of((0, axis.mode), "modes of operation")
            )
            store.on_write(p.MODES_OF_OPERATION + off, 0, on_mode)
            axis.install_option_rules()

        def on_feed(value: int) -> None:
            self.tcp.advance_to(self.clock.now_us)
            self._feed_reference()

        def on_normal_target(value: int) -> None:
            self.normal_target_mm = value * 1e-3

        feed_off = self.axes[od.FEED].axis_offset
        store.on_write(p.TARGET_VELOCITY + feed_off, 0, on_feed)
        store.on_write(p.MAX_PROFILE_VELOCITY + feed_off, 0, on_feed)
        normal_off = self.axes[od.NORMAL].axis_offset
        store.on_write(p.TARGET_POSITION + normal_off, 0, on_normal_target)
