"""Closed-loop adaptive force control, pure Python (no bus): the source's simulation case.

The feed axis (devices/plants/robot_feed_axis.py) and the milling process
(devices/plants/milling.py) are stepped at 2 kHz (8 sub-steps per host cycle,
the reference held, the milling plant fed each sub-step's mean velocity); the
host controller (controllers/machining_adaptive.py) runs at 250 Hz on the
noisy samples at each cycle boundary (JR3 force noise 0.2 N, velocity noise
0.05 mm/s), the same ordering as a stepped bus cycle: the reference computed
from the samples at t_k is applied over [t_k, t_k+1).

Case ``machining_sim``: v0 = 6 mm/s, f_r = 20 N, K_f = 50 N/mm; D_f 1 N s/mm,
steps to 0.5 at 4 s and to 0.35 at 8 s, a continuous decrease to 0.25 over
12-18 s, a step up to 0.5 at 20 s; 24 s (feed 6 to 80 mm/s). The robot model is identified first
(PRBS around 10 mm/s, tool in free air, 10 s), as the host program will.

    PYTHONPATH=. python tests/test_machining_closed_loop.py    # prints the figures
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.machining_adaptive import AdaptiveForceController
from controllers.machining_identification import fit_percent, identify_arx, prbs
from devices.plants.milling import PRESETS, DfSchedule, MillingProcess
from devices.plants.robot_feed_axis import RobotFeedAxis

DT = 0.004
SUB = 8
F_NOISE = 0.2
V_NOISE = 0.05
SIM_SCHEDULE = DfSchedule(
    [
        (0.0, 1.0),
        (4.0, 1.0),
        (4.0, 0.5),
        (8.0, 0.5),
        (8.0, 0.35),
        (12.0, 0.35),
        (18.0, 0.25),
        (20.0, 0.25),
        (20.0, 0.5),
    ]
)
SIM_DURATION = 24.0
BAND = 0.05  # settling band, fraction of f_r


def identify(seed: int = 1, seconds: float = 10.0):
    """PRBS on v_r around 10 mm/s (+-5, 40-120 ms levels), free air; fit on the first
    60 %, fit % on the rest (against the noisy measurement and the truth)."""
    rng = np.random.default_rng(seed)
    axis = RobotFeedAxis(step_s=DT)
    n = int(seconds / DT)
    u = prbs(n, 10.0, 5.0, min_hold=10, seed=seed + 1)
    truth = np.empty(n)
    for i, ui in enumerate(u):
        truth[i] = axis.velocity_mm_s
        axis.step(ui)
    measured = truth + rng.normal(0.0, V_NOISE, n)
    split = int(0.6 * n)
    model = identify_arx(u[:split], measured[:split], order=3, dt_s=DT)
    sim = model.simulate(u)
    return (
        model,
        fit_percent(measured[split:], sim[split:]),
        fit_percent(truth[split:], sim[split:]),
    )


def simulate(
    model,
    adaptive: bool,
    schedule=SIM_SCHEDULE,
    duration=SIM_DURATION,
    f_r=20.0,
    v0=6.0,
    k_f=PRESETS["simulation"],
    seed: int = 3,
):
    rng = np.random.default_rng(seed)
    axis = RobotFeedAxis(step_s=DT / SUB)
    mill = MillingProcess(stiffness_n_per_mm=k_f, damping=schedule)
    ctrl = AdaptiveForceController(model, k_f, f_r, v0, adaptive=adaptive)
    n = int(round(duration / DT))
    t = np.arange(n) * DT
    force = np.empty(n)
    v_ref = np.empty(n)
    estimate = np.empty(n)
    f_noise = rng.normal(0.0, F_NOISE, n)
    v_noise = rng.normal(0.0, V_NOISE, n)
    for k in range(n):
        force[k] = mill.force_n
        u = ctrl.step(mill.force_n + f_noise[k], axis.velocity_mm_s + v_noise[k])
        v_ref[k] = u
        estimate[k] = ctrl.rls.estimate
        for _ in range(SUB):
            mean_v = axis.step(u)
            mill.step(mean_v, DT / SUB)
    start = ctrl.start_cycle * DT if ctrl.start_cycle is not None else math.inf
    return dict(
        t=t,
        force=force,
        v_ref=v_ref,
        estimate=estimate,
        start_s=start,
        designs=ctrl.lq.designs,
        removed_mm=mill.removed_mm,
        f_r=f_r,
        schedule=schedule,
        duration=duration,
    )


def metrics(run) -> dict:
    t, f, f_r = run["t"], run["force"], run["f_r"]
    events = [run["start_s"]] + [s for s in run["schedule"].steps_at() if s > run["start_s"]]
    ends = events[1:] + [run["duration"]]
    out = {"start_s": run["start_s"], "segments": []}
    for begin, end in zip(events, ends):
        sel = (t >= begin) & (t < end)
        err = f[sel] - f_r
        outside = np.nonzero(np.abs(err) > BAND * f_r)[0]
        settle = (t[sel][outside[-1]] - begin + DT) if len(outside) else 0.0
        overshoot = (
            max(0.0, np.max(f[sel]) - f_r) if begin == run["start_s"] else np.max(np.abs(err))
        )
        out["segments"].append(
            dict(
                at_s=begin,
                rms_n=float(np.sqrt(np.mean(err**2))),
                peak_deviation_n=float(overshoot),
                settling_s=float(settle),
            )
        )
    after = t >= run["start_s"] + 1.0
    out["rms_n"] = float(np.sqrt(np.mean((f[after] - f_r) ** 2)))
    return out


@pytest.fixture(scope="module")
def model():
    return identify()[0]


@pytest.fixture(scope="module")
def runs(model):
    return {mode: simulate(model, adaptive=(mode == "adaptive")) for mode in ("adaptive", "fixed")}


def test_identification_fits_the_feed_axis():
    model, fit_measured, fit_truth = identify()
    assert fit_truth > 99.0, fit_truth
    assert fit_measured > 95.0, fit_measured
    assert abs(model.static_gain() - 1.0) < 0.01
    # the discrete poles are the robot's (6 Hz real, 9 Hz / 0.5 pair), within 2 %
    poles = np.roots([1.0, *model.arx_a])
    hz = sorted(np.abs(np.log(poles)) / DT / (2 * math.pi))
    assert hz[0] == pytest.approx(6.0, rel=0.02) and hz[1] == pytest.approx(9.0, rel=0.02)


def test_rls_converges_and_the_controller_starts_after_the_excitation(runs):
    run = runs["adaptive"]
    assert 1.0 <= run["start_s"] < 2.0
    t, est = run["t"], run["estimate"]
    # the estimate follows D_f within 5 % one second after each step, and through the ramp
    for when in (3.9, 7.9, 11.9, 15.0, 17.9, 23.9):
        k = int(when / DT)
        assert est[k] == pytest.approx(SIM_SCHEDULE(t[k]), rel=0.05), (when, est[k])


def test_adaptive_force_tracks_the_reference_through_the_steps(runs):
    m = metrics(runs["adaptive"])
    start, *steps = m["segments"]
    assert start["peak_deviation_n"] < 0.10 * 20.0, start  # small overshoot at the start
    assert start["settling_s"] < 1.0
    for seg in steps:
        assert seg["settling_s"] < 0.5, seg
    assert m["rms_n"] < 1.2
    assert runs["adaptive"]["designs"] >= 4  # re-designed after the estimate moved


def test_fixed_damping_handles_the_steps_worse(runs):
    """The source: with D_f fixed at 1 the response is slow and the D_f steps are
    handled poorly; adapted, fast and well damped."""
    adaptive, fixed = metrics(runs["adaptive"]), metrics(runs["fixed"])
    assert fixed["rms_n"] > 1.2 * adaptive["rms_n"], (fixed["rms_n"], adaptive["rms_n"])
    worse = [
        f["settling_s"] > a["settling_s"]
        for a, f in zip(adaptive["segments"][1:], fixed["segments"][1:])
    ]
    assert sum(worse) >= len(worse) - 1, (adaptive["segments"], fixed["segments"])
    assert runs["fixed"]["designs"] == 1


def test_the_run_is_deterministic(model):
    a = simulate(model, adaptive=True, duration=6.0)
    b = simulate(model, adaptive=True, duration=6.0)
    assert a["force"].tobytes() == b["force"].tobytes()


if __name__ == "__main__":
    mdl, fit_m, fit_t = identify()
    print(
        f"identified a={mdl.arx_a} b={mdl.arx_b} gain={mdl.static_gain():.4f} "
        f"fit(measured)={fit_m:.2f}% fit(truth)={fit_t:.2f}% noise_var={mdl.noise_var:.3g}"
    )
    for mode in ("adaptive", "fixed"):
        r = simulate(mdl, adaptive=(mode == "adaptive"))
        m = metrics(r)
        print(
            f"{mode}: start {m['start_s']:.3f} s, RMS after start+1 s {m['rms_n']:.3f} N, "
            f"designs {r['designs']}, removed {r['removed_mm']:.1f} mm"
        )
        for seg in m["segments"]:
            print(
                f"   from {seg['at_s']:6.3f} s: RMS {seg['rms_n']:.3f} N, peak dev "
                f"{seg['peak_deviation_n']:.2f} N, settling {seg['settling_s']:.3f} s"
            )
