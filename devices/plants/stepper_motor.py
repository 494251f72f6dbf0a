"""Open-loop stepper motor shaft: real rotor position versus issued pulse count.

The source paper drives each tentacle cable with a 3-phase stepper motor
through a pulse/direction interface without rotation monitoring, at
200..10000 steps/rev and 2 N*m nominal (pull-out) torque.  This model gives
the world the real shaft angle; the controller only knows the pulse count.

Model, per `update` (one simulation time step):
  * The drive's electrical angle follows the issued pulse position
    (float steps).  The rotor locks to it with a load angle: a hybrid
    stepper's torque/displacement curve is T_hold*sin(2*pi*x/P), so a load
    torque T shifts the rotor by x = P/(2*pi)*asin(T/T_hold) (at most P/4).
  * Pull-out torque falls with step rate f [steps/s]:
        T_po(f) = T_nominal / (1 + f / f_corner),
    f_corner = corner_speed_rev_s * steps_per_rev (the curve is a property of
    shaft speed, so it does not change with the configured resolution).
  * If |load torque| > T_po(f), the rotor slips: it drops one electrical
    period P in the direction of the load torque and re-locks there (one slip
    event per update; a sustained overload slips again next update).  The
    steps are lost in whole periods, so the real angle drifts from the pulse
    count by a multiple of P.

Electrical period choice: a hybrid stepper re-locks only at an equivalent
equilibrium one rotor tooth pitch (360 deg / rotor_teeth) away.  For the
3-phase motor assumed here (50 rotor teeth) that is 7.2 deg = 6 native
3-phase full steps of 1.2 deg (for a 2-phase motor it would be 4 full steps
of 1.8 deg).  In the drive's configured resolution P = steps_per_rev /
rotor_teeth steps: 4 at 200 steps/rev ... 200 at 10000 steps/rev (all the
paper's resolutions 200, 400, 500, 1000, ..., 10000 divide by 50).

Units: steps (pulses of the configured resolution), rad, N*m, s.  The load
torque is the torque the load applies to the shaft, positive in the +step
direction.  Plain floats only: a call costs about a microsecond.
"""

from __future__ import annotations

import math


class StepperShaft:
    """One open-loop stepper axis (see module docstring)."""

    __slots__ = (
        "steps_per_rev",
        "steps_per_period",
        "nominal_torque_nm",
        "_corner_rate_hz",
        "_load_angle_steps",
        "_rad_per_step",
        "_held_pull_out_nm",
        "_commanded_steps",
        "_real_steps",
        "_lost_steps",
        "_slip_events",
    )

    def __init__(
        self,
        steps_per_rev: int = 200,
        pull_out_torque_nm: float = 2.0,
        corner_speed_rev_s: float = 2.5,
        rotor_teeth: int = 50,
        initial_steps: float = 0.0,
    ) -> None:
        if steps_per_rev <= 0 or rotor_teeth <= 0 or steps_per_rev % rotor_teeth:
            raise ValueError("steps_per_rev must be a positive multiple of rotor_teeth")
        if pull_out_torque_nm <= 0.0 or corner_speed_rev_s <= 0.0:
            raise ValueError("pull-out torque and corner speed must be > 0")
        self.steps_per_rev = steps_per_rev
        self.steps_per_period = steps_per_rev // rotor_teeth
        self.nominal_torque_nm = pull_out_torque_nm
        self._corner_rate_hz = corner_speed_rev_s * steps_per_rev
        self._load_angle_steps = self.steps_per_period / (2.0 * math.pi)
        self._rad_per_step = 2.0 * math.pi / steps_per_rev
        self._held_pull_out_nm = self.pull_out_torque_nm(0.0)
        self._commanded_steps = float(initial_steps)
        self._real_steps = float(initial_steps)
        self._lost_steps = 0
        self._slip_events = 0

    def pull_out_torque_nm(self, step_rate_hz: float) -> float:
        """T_po(f) = T_nominal / (1 + |f| / f_corner), f in steps/s."""
        return self.nominal_torque_nm / (1.0 + abs(step_rate_hz) / self._corner_rate_hz)

    def update(self, commanded_steps: float, load_torque_nm: float, dt_s: float) -> float:
        """Advance one time step dt_s > 0 to the issued pulse position; return the real position
        [steps]."""
        rate_hz = (commanded_steps - self._commanded_steps) / dt_s
        self._commanded_steps = commanded_steps
        # pull_out_torque_nm(rate_hz), written out (per axis per cycle)
        pull_out = self.nominal_torque_nm / (1.0 + abs(rate_hz) / self._corner_rate_hz)
        if load_torque_nm > pull_out:
            self._lost_steps -= self.steps_per_period
            self._slip_events += 1
        elif load_torque_nm < -pull_out:
            self._lost_steps += self.steps_per_period
            self._slip_events += 1
        ratio = max(-1.0, min(1.0, load_torque_nm / self.nominal_torque_nm))
        self._real_steps = (
            commanded_steps - self._lost_steps + self._load_angle_steps * math.asin(ratio)
        )
        return self._real_steps

    def hold(self, load_torque_nm: float) -> bool:
        """``update`` at standstill (the issued position as in the last update, so a zero
        pulse rate), worked out the same way, if the rotor holds the load; a slip is left to
        ``update``: returns False and changes nothing."""
        pull_out = self._held_pull_out_nm
        if not -pull_out <= load_torque_nm <= pull_out:
            return False
        ratio = max(-1.0, min(1.0, load_torque_nm / self.nominal_torque_nm))
        self._real_steps = (
            self._commanded_steps - self._lost_steps + self._load_angle_steps * math.asin(ratio)
        )
        return True

    @property
    def commanded_steps(self) -> float:
        """Issued pulse position [steps] (what the controller knows)."""
        return self._commanded_steps

    @property
    def real_steps(self) -> float:
        """Real rotor position [steps], including slips and load angle."""
        return self._real_steps

    @property
    def real_angle_rad(self) -> float:
        """Real shaft angle [rad]."""
        return self._real_steps * self._rad_per_step

    @property
    def lost_steps(self) -> int:
        """Issued minus executed steps, a signed multiple of steps_per_period
        (positive: the rotor fell back against the +step direction)."""
        return self._lost_steps

    @property
    def slip_events(self) -> int:
        """Number of slip events (each loses one electrical period)."""
        return self._slip_events
