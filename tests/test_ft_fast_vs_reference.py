"""The F/T chain's per-sample fast forms against their reference forms, bit for bit.

Each fast form does the same floating-point operations in the same order as the form
it replaced (kept as the reference), only in plain floats and lists instead of numpy
arrays, per-channel method calls and per-sample dictionary reads:

- the PD3 DAQ's ADC sample (`Pd3Daq` against `ReferencePd3Daq`): every register and
  every frame, through scaling changes, autozero, channels off, open circuits, codes at
  the ADC's rails and at half-LSB ties, and PVs beyond REAL32;
- the PD3 sensor array (`Pd3Array.step_list` against `ReferencePd3Array`): outputs and
  channel states through every fault, step lengths that change and zero steps;
- the fault-tolerant estimator (`FaultTolerantEstimator` against
  `ReferenceFaultTolerantEstimator`): every field of the estimate, fault-free, one and
  two faults, both eq. (12) forms, on the shell and on the planar arrangement;
- the F/T world's schedule (support forces computed once per span of the load schedule,
  faults applied only at their window edges) against evaluating it at every sample.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from controllers import ft_redundancy as ftr
from devices.pd3.daq import Pd3Daq, ReferencePd3Daq
from devices.plants.pd3_sensor import (
    FAULT_PARAMS,
    Pd3Array,
    Pd3Channel,
    Pd3Spec,
    ReferencePd3Array,
)
from devices.plants.shell_end_effector import (
    PlanarEndEffector,
    ReferencePlanarEndEffector,
    ShellEndEffector,
    ShellGeometry,
)
from hil.clock import SteppedClock
from hil.protocols import pd3_daq_od as od
from hil.worlds.ft import (
    PLANAR_CHANNELS,
    FtShellWorld,
    applied_wrench,
    tilt_rad,
    wave_terms,
    wave_wrench,
    wave_wrench_of,
)

N = od.N_CHANNELS


def bits(value):
    """A value as its exact bits (floats by their IEEE 754 double, so -0.0 != 0.0 and NaN
    equals NaN), other values as they are."""
    return ("f", struct.pack("<d", value)) if isinstance(value, float) else (type(value), value)


def same_bits(a, b) -> bool:
    return len(a) == len(b) and all(bits(x) == bits(y) for x, y in zip(a, b))


# --- the DAQ ------------------------------------------------------------------------


class Port:
    """A bus port that keeps what the device sends."""

    def __init__(self):
        self.frames: list[tuple[int, bytes]] = []

    def send(self, can_id: int, data: bytes) -> None:
        self.frames.append((can_id, bytes(data)))

    def subscribe(self, can_id, handler) -> None:
        pass

    def unsubscribe(self, can_id, handler) -> None:
        pass


def bridge_inputs(cycles: int, seed: int) -> list[tuple[list[float], list[bool]]]:
    """Per cycle nine bridge voltages and open-circuit flags: loaded channels with noise,
    stretches beyond the ADC's +-1250 mV rails, exact half-LSB ties, -0.0, and open
    circuits that come and go."""
    rng = np.random.default_rng(seed)
    lsb = od.ADC_LSB_MV
    inputs = []
    for k in range(cycles):
        mv = (400.0 * np.sin(0.01 * k + np.arange(N)) + rng.normal(0.0, 0.5, N)).tolist()
        if 100 <= k < 130:
            mv[2] = 1300.0 + k  # beyond the positive rail
            mv[6] = -1251.0
        if k % 17 == 0:
            mv[4] = (round(mv[4] / lsb) + 0.5) * lsb  # a tie: rounds half to even
            mv[5] = -0.0
        if k % 29 == 0:
            mv[7] = (od.ADC_RANGE_MV / lsb - 0.5) * lsb  # 32767.5 codes: the rail itself
        opens = [False] * N
        if 200 <= k < 260:
            opens[1] = True
        if 240 <= k < 250:
            opens[8] = True
        inputs.append((mv, opens))
    return inputs


#: (cycle, index, sub, value): register writes as an SDO download makes them
DAQ_WRITES = (
    (20, od.AI_SCALING_2_FV, 3, 612.5),
    (40, od.AI_INPUT_OFFSET, 5, 0.25),
    (60, od.AI_OPERATING_MODE, 2, 0),
    (90, od.AI_OPERATING_MODE, 2, 1),
    (150, od.AI_DECIMAL_DIGITS_PV, 4, 1),
    (170, od.AI_AUTOZERO, 7, od.AUTOZERO_SIGNATURE),
    (300, od.AI_SCALING_2_PV, 1, 3.0e38),  # PV1 beyond REAL32: +-inf
    (300, od.AI_SCALING_2_FV, 1, 1.0e-3),
    (330, od.AI_SCALING_1_PV, 1, -2.0),
    (360, od.AI_SCALING_2_PV, 1, 15.0),
    (360, od.AI_SCALING_2_FV, 1, 700.0),
    (380, od.AI_OPERATING_MODE, 9, 0),
)


def run_daq(factory, inputs) -> tuple[list, list]:
    clock = SteppedClock(1000)
    daq = factory(16, clock)
    port = Port()
    daq.attach(port)
    daq.start()
    feed = {"k": 0}
    daq.analog_input = lambda t_s: (list(inputs[feed["k"]][0]), list(inputs[feed["k"]][1]))
    registers = []
    for k in range(len(inputs)):
        for cycle, index, sub, value in DAQ_WRITES:
            if cycle == k:
                daq.store.write_value(index, sub, value)
        clock.step()
        feed["k"] = k
        daq.step(clock.now_us)
        registers.append(sorted(daq.store.values.items()))
    return registers, port.frames


def test_the_daq_sample_writes_the_registers_and_frames_of_the_reference():
    inputs = bridge_inputs(400, seed=3)
    fast_registers, fast_frames = run_daq(Pd3Daq, inputs)
    ref_registers, ref_frames = run_daq(ReferencePd3Daq, inputs)
    assert fast_frames == ref_frames
    assert any(can_id == 0x80 + 16 for can_id, _ in ref_frames), "open circuits sent EMCY"
    for k, (fast, ref) in enumerate(zip(fast_registers, ref_registers)):
        assert [key for key, _ in fast] == [key for key, _ in ref]
        assert same_bits([v for _, v in fast], [v for _, v in ref]), f"cycle {k}"
    pv1 = dict(ref_registers[310])[(od.AI_INPUT_PV, 1)]
    assert math.isinf(pv1), "the REAL32 overflow was exercised"


def test_the_daq_without_a_world_reads_zero_like_the_reference():
    for factory in (Pd3Daq, ReferencePd3Daq):
        daq = factory(16, SteppedClock(1000))
        assert daq.store.get(od.AI_INPUT_PV, 1) == 0.0 and daq.codes == [0] * N


# --- the sensor array -------------------------------------------------------------


def test_the_array_step_is_the_channel_by_channel_step():
    spec = Pd3Spec()  # linearity, hysteresis and noise on
    fast, ref = (
        cls(spec=spec, rng=np.random.default_rng(21)) for cls in (Pd3Array, ReferencePd3Array)
    )
    rng = np.random.default_rng(5)
    faults = {
        50: (1, "disconnected", {"reads": "rail", "polarity": -1}),
        80: (3, "peeling", {"gain": 0.5, "drift_mv_per_s": 8.0}),
        120: (4, "stuck", {}),
        150: (5, "offset", {"offset_n": 1.5}),
        170: (6, "noise_burst", {"rms_n": 0.3}),
        200: (7, "saturated", {"polarity": 1}),
        230: (1, "clear", {}),
        260: (3, "clear", {}),
    }
    assert {f for _, f, _ in faults.values()} - {"clear"} == set(FAULT_PARAMS)
    t_s, railed = 0.0, set()
    for k in range(400):
        if k in faults:
            channel, fault, params = faults[k]
            for array in (fast, ref):
                if fault == "clear":
                    array.channels[channel].clear_fault()
                else:
                    array.channels[channel].inject(fault, t_s, **params)
        dt_s = (0.0, 1e-3, 0.999e-3, 2.5e-3)[k % 4] if k % 7 else 1e-3
        t_s += dt_s
        forces = (20.0 * np.sin(0.02 * k + np.arange(9)) + rng.normal(0.0, 1.0, 9)).tolist()
        got, expected = fast.step_list(forces, dt_s, t_s), ref.step_list(forces, dt_s, t_s)
        assert same_bits(got, expected), f"sample {k}"
        for a, b in zip(fast.channels, ref.channels):
            assert same_bits(
                [a.filtered_n, a._play_fs, a._last_mv], [b.filtered_n, b._play_fs, b._last_mv]
            )
            assert (a.over_range, a.open_circuit) == (b.over_range, b.open_circuit)
        railed |= {i for i, ch in enumerate(fast.channels) if ch.over_range and ch.fault is None}
    assert railed, "a healthy channel reached the amplifier's rail"


def test_the_array_draws_the_normals_nine_at_a_time_would_give():
    """Drawn ahead in blocks, the noise is the stream of one draw of nine per sample."""
    array = Pd3Array(rng=np.random.default_rng(8))
    twin = np.random.default_rng(8)
    for ch in array.channels:  # the construction's draws, in their order
        twin.uniform(500.0, 900.0), twin.uniform(-0.02, 0.02), twin.uniform(0.0, 0.02)
    drawn = [array._normals(9) for _ in range(300)]
    assert drawn == [twin.standard_normal(9).tolist() for _ in range(300)]


def test_the_arrays_open_circuit_list_is_replaced_not_written_when_a_fault_changes():
    """The world hands the DAQ the array's own open-circuit list every sample: a list it was
    given keeps its values, and a fault that starts or ends gives a new list."""
    array = Pd3Array(rng=np.random.default_rng(3))
    given = array.open_circuit_list()
    array.step_list([1.0] * 9, 1e-3, 1e-3)
    assert array.open_circuit_list() is given
    array.channels[4].inject("disconnected", 0.0)
    now = array.open_circuit_list()
    assert given == [False] * 9 and now == [i == 4 for i in range(9)]
    assert array.channels[4].open_circuit and array.open_circuit.tolist() == now
    array.channels[2].inject("stuck", 0.0)  # not an open circuit: the same list
    assert array.open_circuit_list() is now
    array.channels[4].clear_fault()
    assert now == [i == 4 for i in range(9)] and array.open_circuit_list() == [False] * 9
    lone = Pd3Channel(rng=np.random.default_rng(3))  # a channel outside an array: its own slot
    lone.inject("disconnected", 0.0)
    assert lone.open_circuit and lone.step(1.0, 1e-3, 1e-3) == 0.0 and not array.channels[0].fault


# --- the estimator ------------------------------------------------------------------


def shell_calibration() -> ftr.Calibration:
    shell = ShellEndEffector(
        ShellGeometry(sensor_incline_rad=math.radians(60), sensor_twist_rad=math.radians(30))
    )
    return ftr.calibration_from_t_inv(shell.true_t_inv())


def planar_calibration() -> ftr.Calibration:
    t = ftr.contact_matrix_planar(
        [[0.12 * math.cos(a), 0.12 * math.sin(a)] for a in (0.0, 2.1, 4.2)]
    )
    return ftr.calibration_from_t_inv(np.linalg.pinv(t))


def samples(calibration: ftr.Calibration, count: int, seed: int) -> list[list[float]]:
    """Fault-free, one-fault and two-fault samples of loads the calibration knows."""
    rng = np.random.default_rng(seed)
    n, p = calibration.t_inv.shape
    out = []
    for k in range(count):
        wrench = rng.normal(0.0, 5.0, p)
        sample = calibration.t_inv @ wrench + rng.normal(0.0, 0.01, n)
        kind = k % 4
        if kind >= 1:
            sample[rng.integers(n)] += rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 4.0)
        if kind == 3:
            sample[rng.integers(n)] += rng.uniform(-3.0, 3.0)
        out.append(sample.tolist())
    return out


def same_estimate(a: ftr.Estimate, b: ftr.Estimate) -> bool:
    return (
        same_bits(a.wrench.tolist(), b.wrench.tolist())
        and same_bits(a.raw_wrench.tolist(), b.raw_wrench.tolist())
        and a.faulty == b.faulty
        and same_bits(list(a.fault_sizes), [float(v) for v in b.fault_sizes])
        and same_bits([a.statistic, a.residual_energy], [b.statistic, float(b.residual_energy)])
        and (a.ambiguous, a.alternative, a.unexplained)
        == (bool(b.ambiguous), b.alternative, bool(b.unexplained))
    )


@pytest.mark.parametrize("geometry", ["shell", "planar"])
@pytest.mark.parametrize("max_faults", [1, 2])
@pytest.mark.parametrize("normalisation", ["exact", "source"])
def test_the_estimator_step_is_the_reference_step(geometry, max_faults, normalisation):
    calibration = shell_calibration() if geometry == "shell" else planar_calibration()
    options = dict(
        threshold=0.05,
        max_faults=max_faults,
        normalisation=normalisation,
        energy_threshold=0.004 if max_faults == 2 else None,
    )
    fast = ftr.FaultTolerantEstimator(calibration, **options)
    ref = ftr.ReferenceFaultTolerantEstimator(calibration, **options)
    other = "source" if normalisation == "exact" else "exact"
    seen = set()
    for k, sample in enumerate(samples(calibration, 400, seed=max_faults)):
        got, expected = fast.step(sample), ref.step(np.array(sample))
        assert same_estimate(got, expected), f"sample {k}: {got} != {expected}"
        assert same_bits(
            fast.wrench_in_form(sample, got, other).tolist(),
            ref.wrench_in_form(np.array(sample), expected, other).tolist(),
        )
        seen.add((len(got.faulty), got.ambiguous, got.unexplained))
    sizes = {size for size, _, _ in seen}
    assert sizes == ({0, 1, 2} if max_faults == 2 else {0, 1}), seen


def test_the_estimator_refuses_a_sample_of_the_wrong_length():
    fast = ftr.FaultTolerantEstimator(shell_calibration(), threshold=0.1)
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        fast.step([0.0] * 8)
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        fast.step(np.zeros((9, 1)))


# --- the world's schedule ---------------------------------------------------------


def test_the_shell_world_evaluates_its_schedule_as_at_every_sample():
    params = FtShellWorld.parse(
        "test.toml",
        {
            "load": [
                {"t_s": 0.010, "until_s": 0.030, "force_n": [0.0, 0.0, -9.8], "frame": "world"},
                {"t_s": 0.020, "until_s": 0.050, "moment_nm": [0.1, 0.0, 0.2]},
                {"t_s": 0.031, "until_s": 0.032, "force_n": [1.0, 2.0, 0.0]},  # one sample
            ],
            "tilt": [[0.0, 0.0], [0.025, 20.0]],
            "fault": [
                {
                    "name": "a",
                    "channel": 2,
                    "fault": "offset",
                    "t_s": 0.012,
                    "until_s": 0.022,
                    "params": {"offset_n": 1.0},
                },
                {
                    "name": "b",
                    "channel": 5,
                    "fault": "reads_n",
                    "t_s": 0.015,
                    "until_s": 0.040,
                    "params": {"value_n": 2.0},
                },
                {"name": "c", "channel": 2, "fault": "stuck", "t_s": 0.030, "until_s": 0.035},
                {"name": "d", "channel": 2, "fault": "saturated", "t_s": 0.036, "until_s": 0.037},
            ],
        },
    )
    daq = Pd3Daq(16, SteppedClock(1000))
    world = FtShellWorld([daq], params, seed=4)
    for k in range(60):
        t_s = k * 1e-3
        millivolts, open_circuit = world.sample(t_s)
        wrench = applied_wrench(params, t_s)
        expected = world.plant.support_forces(wrench, gravity_tilt_rad=tilt_rad(params, t_s))
        assert same_bits(world.true_forces_n, expected.tolist()), f"t = {t_s}"
        active = {f["name"] for f in params["fault"] if f["t_s"] <= t_s < f["until_s"]}
        channel2 = world.sensors.channels[1].fault
        assert channel2 == (
            "offset"
            if "a" in active
            else "stuck"
            if "c" in active
            else "saturated"
            if "d" in active
            else None
        )
        if "b" in active:
            sensitivity = world.sensors.channels[4].sensitivity_mv_per_fs
            assert millivolts[4] == 2.0 / 15.0 * sensitivity
        assert open_circuit == [False] * N


# --- the planar world ----------------------------------------------------------------


def test_the_planar_disc_step_is_the_two_products_and_their_sum():
    """``affine_step`` against the fixed-order products Phi x and Gamma u summed after:
    the disc's state over changing step lengths and wrenches, bit for bit."""
    fast, ref = PlanarEndEffector(), ReferencePlanarEndEffector()
    rng = np.random.default_rng(11)
    for k in range(600):
        dt_s = (1e-3, 0.999e-3, 2.5e-3, 0.0, 1e-3 / 3)[k % 5] if k % 11 else 1e-3
        wrench = (rng.normal(0.0, 2.0, 3) * (0.0 if k % 97 == 5 else 1.0)).tolist()
        fast.step(wrench, dt_s)
        ref.step(wrench, dt_s)
        assert same_bits(fast._state, ref._state), f"step {k}"
        forces = [0.0] * 9
        for channel, force in zip(PLANAR_CHANNELS, ref.channel_forces_list()):
            forces[channel] = force
        assert same_bits(fast.channel_forces_xy0(), forces)
    with pytest.raises(ValueError, match="dt_s"):
        fast.step([0.0, 0.0, 0.0], -1e-3)


def test_the_planar_worlds_waves_are_wave_wrench():
    waves = [
        {"component": "fx", "amplitude": 1.0, "omega_rad_s": 1.0, "shape": "sin"},
        {"component": "fy", "amplitude": 1.0, "omega_rad_s": 1.3, "shape": "cos"},
        {"component": "mz", "amplitude": 0.1, "omega_rad_s": 0.1, "shape": "sin"},
        {"component": "fx", "amplitude": -0.3, "omega_rad_s": 7.0, "shape": "cos"},
    ]
    terms = wave_terms(waves)
    for k in range(2000):
        t_s = k * 1.7e-3
        assert same_bits(wave_wrench_of(terms, t_s), wave_wrench(waves, t_s)), f"t = {t_s}"
