"""The drive's signal chain: 12-bit D/A and A/D, PWM power stage with its bandwidth.

What the host's numbers go through before they are volts on the motor, and
what the motor current goes through before it is a number in a TPDO:

- D/A: ±10 V, 12 bits, LSB 20 V / 4096 = 4.883 mV; a code is
  round(v / LSB) clamped to -2048..2047 (so +10 V reads back as 9.995 V);
- A/D: the same converter on the current-sense signal (V/A scale);
- power stage: the D/A volts times the drive gain are the commanded motor
  voltage, limited to the DC link and applied as a PWM duty in 1/1000 steps
  (40 MHz counter, 20 kHz centre-aligned: ±1000 counts), averaged over each
  PWM period (no switching ripple: the electrical time constant of 1250 µs
  is 25 PWM periods), through a first-order lag for the stage's bandwidth.
"""

from __future__ import annotations

import math

CONVERTER_BITS = 12
FULL_SCALE_V = 10.0
LSB_V = 2 * FULL_SCALE_V / (1 << CONVERTER_BITS)
CODE_MIN, CODE_MAX = -(1 << (CONVERTER_BITS - 1)), (1 << (CONVERTER_BITS - 1)) - 1
DUTY_STEPS = 1000  # PWM duty resolution, per sign


def converter_code(volts: float) -> int:
    """The 12-bit code of an analogue value (D/A input or A/D reading)."""
    code = round(volts / LSB_V)
    return CODE_MIN if code < CODE_MIN else CODE_MAX if code > CODE_MAX else code


def code_volts(code: int) -> float:
    return code * LSB_V


class PowerStage:
    """Commanded motor volts to the average volts of each PWM period."""

    __slots__ = ("dc_link_v", "bandwidth_hz", "applied_v", "_commanded_v", "_decay")

    def __init__(self, dc_link_v: float, bandwidth_hz: float):
        self.dc_link_v = dc_link_v
        self.bandwidth_hz = bandwidth_hz
        self.applied_v = 0.0
        self._commanded_v = 0.0
        self._decay: dict[float, tuple[float, float]] = {}

    def command(self, motor_v: float) -> float:
        """New duty for the coming PWM periods; returns the quantised voltage it stands for."""
        self._commanded_v = self.duty_volts(motor_v)
        return self._commanded_v

    def duty_volts(self, motor_v: float) -> float:
        """The voltage of the duty that ``command(motor_v)`` sets (limited, quantised)."""
        limit = self.dc_link_v
        motor_v = -limit if motor_v < -limit else limit if motor_v > limit else motor_v
        return round(motor_v / limit * DUTY_STEPS) * limit / DUTY_STEPS

    def off(self) -> None:
        self.applied_v = self._commanded_v = 0.0

    def factors(self, dt_s: float) -> tuple[float, float]:
        """(decay of the lag over ``dt_s``, factor of its mean over ``dt_s``), cached."""
        factors = self._decay.get(dt_s)
        if factors is None:
            tau = 1 / (2 * math.pi * self.bandwidth_hz)
            decay = math.exp(-dt_s / tau)
            factors = self._decay[dt_s] = (decay, tau / dt_s * (1 - decay))
        return factors

    def mean_over(self, dt_s: float) -> float:
        """Advance the bandwidth lag by ``dt_s``; returns the mean applied voltage over it."""
        if self.bandwidth_hz <= 0:
            self.applied_v = self._commanded_v
            return self.applied_v
        decay, mean_factor = self.factors(dt_s)
        target = self._commanded_v
        gap = self.applied_v - target
        self.applied_v = target + gap * decay
        return target + gap * mean_factor
