"""The ramp slope of the manipulator scenarios, from the source's 85.3 N*m (issue 18).

The source reports a peak joint torque of 85.3 N*m for the unloaded arm on its ramp
references. The slope is set so that the unloaded arm, from the scenarios' start
(hanging at rest, theta = (-pi/2, 0)) to their targets (+1 rad, -0.5 rad), with
joint 2's slope half of joint 1's (both arrive together), peaks at 85.3 N*m.

The peak torque over the bus jitters by about +-0.5 N*m from slope to slope (encoder
and torque quantisation: a bisection on it does not converge), so the bisection runs
on the bus loop's unquantised twin: the same controller, plant and timing (the
torque computed from the encoders of SYNC k acts from SYNC k+1, the velocity is the
angle difference over the last cycle), without counts and per mille. It then runs
the unloaded scenario over the bus at that slope and prints both peaks.

    PYTHONPATH=. .venv/bin/python tools/manipulator_ramp_slope.py
"""

from __future__ import annotations

import math
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "manipulator_servo.toml"
SOURCE_PEAK_NM = 85.3
START = (-math.pi / 2, 0.0)
MOVE = (1.0, -0.5)
START_S = 0.1
PERIOD_S = 1e-3
DURATION_S = 3.0


def twin_peaks(slope: float, payload_kg: float = 0.0) -> tuple[float, float]:
    """(joint 1, joint 2) peak |torque| of the unquantised twin of the bus loop."""
    from controllers.manipulator import ManipulatorController
    from devices.plants.two_link_arm import TwoLinkArm, TwoLinkArmParameters

    arm = TwoLinkArm(TwoLinkArmParameters(payload_kg=payload_kg), theta=START)
    controller = ManipulatorController(period_s=PERIOD_S)
    controller.reset(START)
    slopes = (slope, slope / 2)
    applied = (0.0, 0.0)  # what the drives apply over the coming cycle
    pending = (0.0, 0.0)  # the last command, latched at the next SYNC
    previous = START
    peaks = [0.0, 0.0]
    for k in range(round(DURATION_S / PERIOD_S)):
        t = k * PERIOD_S
        if k:
            arm.step(PERIOD_S, applied)
        applied = pending
        theta = arm.theta
        omega = tuple((a - b) / PERIOD_S for a, b in zip(theta, previous)) if k else (0.0, 0.0)
        previous = theta
        travelled = [max(0.0, s * (t - START_S)) for s in slopes]
        reference = tuple(
            s0 + math.copysign(min(d, abs(m)), m) for s0, d, m in zip(START, travelled, MOVE)
        )
        pending = controller.update(theta, omega, reference)
        peaks = [max(p, abs(a)) for p, a in zip(peaks, applied)]
    return peaks[0], peaks[1]


def bus_peaks(slope: float) -> tuple[float, float]:
    """(joint 1, joint 2) peak torque actual (0x6077) of the unloaded scenario over the bus."""
    from hil.scenario import load_scenario, run_scenario

    text = SCENARIO.read_text()
    text = re.sub(r"(?m)^payload_kg = .*$", "payload_kg = 0.0", text)
    text = re.sub(r"(?m)^slope_rad_s = .*$", f"slope_rad_s = [{slope!r}, {slope / 2!r}]", text)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "unloaded.toml"
        path.write_text(text)
        m = run_scenario(load_scenario(path)).metrics
    return m["joint1.peak_torque_nm"], m["joint2.peak_torque_nm"]


def calibrate(target_nm: float = SOURCE_PEAK_NM, low: float = 0.5, high: float = 3.0) -> float:
    """Bisection on joint 1's slope [rad/s] (twin) to a 1e-4 rad/s bracket."""
    if not max(twin_peaks(low)) < target_nm < max(twin_peaks(high)):
        raise ValueError(f"{target_nm} N*m is not bracketed by slopes {low}, {high} rad/s")
    while high - low > 1e-4:
        mid = 0.5 * (low + high)
        if max(twin_peaks(mid)) < target_nm:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def main() -> None:
    slope = round(calibrate(), 3)
    twin = twin_peaks(slope)
    bus = bus_peaks(slope)
    print(f"slope_rad_s = [{slope}, {slope / 2}]")
    print(f"  twin peaks {twin[0]:.2f}, {twin[1]:.2f} N*m; bus peaks {bus[0]}, {bus[1]} N*m")


if __name__ == "__main__":
    sys.exit(main())
