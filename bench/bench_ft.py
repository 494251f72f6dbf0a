"""Fault-tolerant F/T benchmarks: estimator cost per sample, stepped speed of the 3-D scenario.

1. ``FaultTolerantEstimator.step`` (µs per sample) fault-free, with one fault
   and with two faults, next to a baseline in the same run: the same
   single-fault estimate computed the obvious way, re-deriving Q = I − T^inv T
   with a pseudo-inverse every sample and refitting the wrench by least
   squares without the faulty channel. Then what the host program adds per
   sample for the report's second eq. (12) form: ``wrench_in_form`` (what it
   uses), against a second estimator's ``step`` on the same sample.
2. Simulated seconds per wall second of ``ft_wire_disconnection`` (9 channels at
   1 kHz, the DAQ's ADC, the sensor and plant models, the host estimator) on
   the lean in-process bus and on python-can's ``virtual`` interface.

3. Old form against new form of the per-sample F/T chain (issue 14), interleaved
   rounds in one process, medians, the load average printed: the DAQ's ADC sample with
   the ``ft_shell`` world's sensors (``ReferencePd3Daq`` + ``ReferencePd3Array`` against
   ``Pd3Daq`` + ``Pd3Array``), the estimator on the scenario's own samples
   (``ReferenceFaultTolerantEstimator`` against ``FaultTolerantEstimator``), and the four
   ft scenarios' CPU per cycle with the reference forms swapped in against as they run.
4. ``--against REV``: the four ft scenarios' CPU per cycle in the tree of git revision
   REV (exported with ``git archive``) against this tree, each in its own process,
   interleaved (what every change of the branch together bought, world, driver and host
   program included).

5. The ``ft_planar`` world's analogue input per ADC sample: the reference forms of the
   disc, the waves and the sensor array against the world as it runs, interleaved.

    python bench/bench_ft.py [--duration S] [--calls N] [--rounds R] [--against REV]
        [--scenarios NAME ...] [--only-against]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from controllers import ft_redundancy as ftr
from devices.plants.shell_end_effector import ShellEndEffector, ShellGeometry
from benchlib import export_revision, per_call_us, stepped_speed_vs_virtual, tree_cycle_us
from hil.scenario import load_scenario, run_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "ft_wire_disconnection.toml"
FT_SCENARIOS = ("ft_planar", "ft_recognition_delay", "ft_two_faults", "ft_wire_disconnection")


def estimator_costs(calls: int) -> None:
    shell = ShellEndEffector(
        ShellGeometry(sensor_incline_rad=np.radians(60), sensor_twist_rad=np.radians(30))
    )
    t_inv = shell.true_t_inv()
    calibration = ftr.calibration_from_t_inv(t_inv)
    weight = t_inv @ np.array([0, 0, -9.8, 0, 0, 0])
    one = weight.copy()
    one[2] = 0.0
    two = one.copy()
    two[4] += 3.0
    single = ftr.FaultTolerantEstimator(calibration, threshold=0.3)
    double = ftr.FaultTolerantEstimator(
        calibration, threshold=0.3, max_faults=2, energy_threshold=0.09
    )

    def naive(sample=one):
        q = np.eye(9) - t_inv @ np.linalg.pinv(t_inv)
        residual = q @ sample
        scores = np.abs(residual @ q) / np.linalg.norm(q, axis=0)
        j = int(np.argmax(scores))
        keep = [k for k in range(9) if k != j]
        return np.linalg.lstsq(t_inv[keep], sample[keep], rcond=None)[0]

    rows = [
        ("fault-free, max_faults=1", per_call_us(lambda: single.step(weight), calls)),
        ("one fault, max_faults=1", per_call_us(lambda: single.step(one), calls)),
        ("two faults, max_faults=2", per_call_us(lambda: double.step(two), calls)),
    ]
    printed = ftr.FaultTolerantEstimator(calibration, threshold=0.3, normalisation="source")
    estimate = single.step(one)
    other_form = [
        (
            "wrench_in_form, one fault",
            per_call_us(lambda: single.wrench_in_form(one, estimate, "source"), calls),
        ),
        ("second estimator, one fault", per_call_us(lambda: printed.step(one), calls)),
    ]
    baseline = per_call_us(naive, calls)
    print(f"estimator cost per sample ({calls} calls, best of 3), 9 channels:")
    for name, us in rows:
        print(f"  {name:28s} {us:7.2f} us")
    print(
        f"  {'baseline: pinv + lstsq':28s} {baseline:7.2f} us   "
        f"(one-fault step is {baseline / rows[1][1]:.1f}x faster)"
    )
    print("the report's second eq. 12 form (printed, /|q_j|), per sample on top of the step:")
    for name, us in other_form:
        print(f"  {name:28s} {us:7.2f} us   ({us / rows[1][1]:.2f}x the one-fault step)")


def scenario_speed(duration_s: float) -> None:
    stepped_speed_vs_virtual(
        load_scenario(SCENARIO), duration_s, "ft_wire_disconnection (1 kHz, 9 channels)"
    )


def _median_us(samples: list[float]) -> float:
    return statistics.median(samples)


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "?"


def _cpu_per_call_us(step, calls: int) -> float:
    start = time.process_time()
    for _ in range(calls):
        step()
    return (time.process_time() - start) / calls * 1e6


def _shell_world(daq_class, array_class):
    """The ``ft_wire_disconnection`` world's sensors on a DAQ of ``daq_class``, their array
    of ``array_class`` (drawn from the same seed: the same sensors)."""
    import hil.worlds.ft as ft
    from hil.clock import SteppedClock

    clock = SteppedClock(1000)
    daq = daq_class(16, clock)
    saved = ft.Pd3Array
    ft.Pd3Array = array_class
    try:
        ft.FtShellWorld([daq], load_scenario(SCENARIO).cell.world_params, seed=1)
    finally:
        ft.Pd3Array = saved
    return daq, clock


def chain_costs(calls: int, rounds: int) -> None:
    """The DAQ sample with its sensors and the estimator step: reference against fast,
    interleaved rounds of ``calls`` samples each, process CPU."""
    from devices.pd3.daq import Pd3Daq, ReferencePd3Daq
    from devices.plants.pd3_sensor import Pd3Array, ReferencePd3Array

    daqs = {
        "reference": _shell_world(ReferencePd3Daq, ReferencePd3Array),
        "fast": _shell_world(Pd3Daq, Pd3Array),
    }

    def sampler(daq, clock):
        def sample():
            clock.step()
            daq.step(clock.now_us)  # one ADC sample: the world's sensors, then the registers

        return sample

    calibration = ftr.calibration_from_t_inv(
        ShellEndEffector(
            ShellGeometry(sensor_incline_rad=np.radians(60), sensor_twist_rad=np.radians(30))
        ).true_t_inv()
    )
    rng = np.random.default_rng(0)
    samples = []
    for k in range(256):  # fault-free, one fault, two faults, as the scenarios have them
        sample = calibration.t_inv @ rng.normal(0.0, 5.0, 6) + rng.normal(0.0, 0.01, 9)
        if k % 4 >= 2:
            sample[k % 9] += 2.0
        if k % 4 == 3:
            sample[(k + 4) % 9] -= 1.5
        samples.append(sample.tolist())
    options = dict(threshold=0.05, max_faults=2, energy_threshold=0.004)
    estimators = {
        "reference": ftr.ReferenceFaultTolerantEstimator(calibration, **options),
        "fast": ftr.FaultTolerantEstimator(calibration, **options),
    }

    def stepper(estimator):
        feed = iter(range(10**12))

        def step():
            estimator.step(samples[next(feed) % 256])

        return step

    rows = {
        "DAQ sample + sensors (9 ch)": {k: sampler(*v) for k, v in daqs.items()},
        "estimator step (max_faults 2)": {k: stepper(v) for k, v in estimators.items()},
    }
    results = {name: {k: [] for k in forms} for name, forms in rows.items()}
    for _ in range(rounds):  # interleaved: a busy neighbour slows both forms alike
        for name, forms in rows.items():
            for form, step in forms.items():
                results[name][form].append(_cpu_per_call_us(step, calls))
    print(
        f"old form against new form, per sample ({calls} samples x {rounds} interleaved rounds, "
        f"median, process CPU; load {_load()}):"
    )
    for name, forms in results.items():
        ref, fast = _median_us(forms["reference"]), _median_us(forms["fast"])
        print(f"  {name:30s} reference {ref:7.1f} us   fast {fast:7.1f} us   ({ref / fast:.2f}x)")


def world_costs(calls: int, rounds: int) -> None:
    """The ``ft_planar`` world's analogue input per ADC sample (the disc, the waves, the nine
    sensor channels): its reference forms (``ReferencePd3Array``, ``ReferencePlanarEndEffector``,
    ``wave_wrench`` on the schedule's dictionaries, the forces placed one by one) against the
    world as it runs, interleaved rounds, process CPU."""
    import hil.worlds.ft as ft
    from devices.pd3.daq import Pd3Daq
    from devices.plants.pd3_sensor import ReferencePd3Array
    from devices.plants.shell_end_effector import ReferencePlanarEndEffector
    from hil.clock import SteppedClock

    params = load_scenario(ROOT / "scenarios" / "ft_planar.toml").cell.world_params

    class ReferencePlanarWorld(ft.FtPlanarWorld):
        def __init__(self, devices, params, seed=0):
            super().__init__(devices, params, seed)
            self.plant = ReferencePlanarEndEffector()

        def true_forces(self, t_s, dt_s):
            if dt_s > 0:
                wrench = ft.wave_wrench(self.params["wave"], t_s)
                self._applied_at = (t_s, wrench)
                self.plant.step(wrench, dt_s)
            forces = [0.0] * 9
            for channel, force in zip(ft.PLANAR_CHANNELS, self.plant.channel_forces_list()):
                forces[channel] = force
            return forces

    saved = ft.Pd3Array
    ft.Pd3Array = ReferencePd3Array
    try:
        reference = ReferencePlanarWorld([Pd3Daq(16, SteppedClock(1000))], params, seed=1)
    finally:
        ft.Pd3Array = saved
    worlds = {
        "reference": reference,
        "fast": ft.FtPlanarWorld([Pd3Daq(16, SteppedClock(1000))], params, seed=1),
    }

    def sampler(world):
        feed = iter(range(1, 10**12))

        def sample():
            world.sample(next(feed) * 1e-3)

        return sample

    samplers = {form: sampler(world) for form, world in worlds.items()}
    runs = {form: [] for form in worlds}
    for _ in range(rounds):
        for form, sample in samplers.items():
            runs[form].append(_cpu_per_call_us(sample, calls))
    ref, fast = _median_us(runs["reference"]), _median_us(runs["fast"])
    print(
        f"ft_planar world, analogue input per ADC sample ({calls} samples x {rounds} "
        f"interleaved rounds, median, process CPU; load {_load()}):\n"
        f"  reference {ref:6.1f} us   fast {fast:6.1f} us   ({ref / fast:.2f}x)"
    )


@contextmanager
def reference_forms():
    """The reference forms swapped in for the fast ones: the DAQ's sample, the sensor
    array's step, the estimator."""
    import controllers.ft_redundancy as module
    from devices.pd3.daq import Pd3Daq, ReferencePd3Daq
    from devices.plants.pd3_sensor import Pd3Array, ReferencePd3Array

    saved = (Pd3Daq._sample, Pd3Array.step_list, module.FaultTolerantEstimator)
    Pd3Daq._sample = ReferencePd3Daq._sample
    Pd3Array.step_list = ReferencePd3Array.step_list
    module.FaultTolerantEstimator = module.ReferenceFaultTolerantEstimator
    try:
        yield
    finally:
        Pd3Daq._sample, Pd3Array.step_list, module.FaultTolerantEstimator = saved


def _cycle_us(name: str, duration_s: float) -> float:
    scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    result = run_scenario(scenario, duration_s=min(duration_s, scenario.duration_s))
    return result.cpu_s * 1e6 / result.cycles


def scenario_forms(duration_s: float, rounds: int) -> None:
    """Each ft scenario's CPU per cycle with the reference forms and with the fast ones."""
    print(
        f"ft scenarios, first {duration_s:g} s (the whole run if shorter), CPU per cycle: "
        "reference forms against fast "
        f"({rounds} interleaved rounds, median):"
    )
    for name in FT_SCENARIOS:
        runs = {"reference": [], "fast": []}
        for _ in range(rounds):
            with reference_forms():
                runs["reference"].append(_cycle_us(name, duration_s))
            runs["fast"].append(_cycle_us(name, duration_s))
        ref, fast = _median_us(runs["reference"]), _median_us(runs["fast"])
        print(
            f"  {name:24s} reference {ref:6.0f} us ({1e3 / ref:5.2f}x real time)   "
            f"fast {fast:6.0f} us ({1e3 / fast:5.2f}x)   {ref / fast:.2f}x"
        )
    print(f"  (load {_load()})")


def against_revision(revision: str, duration_s: float, rounds: int, names=FT_SCENARIOS) -> None:
    """The ft scenarios (``names``) in the tree of ``revision`` against this tree,
    interleaved."""
    with tempfile.TemporaryDirectory(prefix="bench_ft_") as tmp:
        old = export_revision(revision, tmp)
        print(
            f"ft scenarios, {duration_s:g} s (a scenario's whole run if shorter), CPU per cycle: "
            f"the tree of {revision} against this one ({rounds} interleaved rounds, median, "
            "one process per run):"
        )
        for name in names:
            runs = {"old": [], "new": []}
            for _ in range(rounds):
                runs["old"].append(tree_cycle_us(old, name, duration_s))
                runs["new"].append(tree_cycle_us(ROOT, name, duration_s))
            before, after = _median_us(runs["old"]), _median_us(runs["new"])
            print(
                f"  {name:24s} {revision} {before:6.0f} us ({1e3 / before:5.2f}x real time)   "
                f"this tree {after:6.0f} us ({1e3 / after:5.2f}x)   {before / after:.2f}x"
            )
        print(f"  (load {_load()})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=12.0)
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    parser.add_argument(
        "--against", metavar="REV", help="also time the ft scenarios in git revision REV's tree"
    )
    parser.add_argument(
        "--scenarios",
        nargs="*",
        default=list(FT_SCENARIOS),
        metavar="NAME",
        help="the ft scenarios --against times (default: all four)",
    )
    parser.add_argument(
        "--only-against",
        action="store_true",
        help="with --against: only the revision's tree against this one (and the world rows)",
    )
    args = parser.parse_args()
    if args.only_against and args.against:
        world_costs(max(1, args.calls // 10), args.rounds)
        against_revision(args.against, args.duration, args.rounds, args.scenarios)
        return
    estimator_costs(args.calls)
    scenario_speed(args.duration)
    chain_costs(max(1, args.calls // 10), args.rounds)
    world_costs(max(1, args.calls // 10), args.rounds)
    scenario_forms(args.duration, args.rounds)
    if args.against:
        against_revision(args.against, args.duration, args.rounds, args.scenarios)


if __name__ == "__main__":
    main()
