"""The worlds that feed the JR3 head a cycle's samples at once (``block(times_s)``): the
impact study's dummy and the machining process give, bit for bit, the rows of asking
``world(t)`` sample by sample, and leave their plants in the same state (the payload's
block has its own tests, tests/test_tool_payload.py)."""

from __future__ import annotations

import math

import numpy as np

from devices.bldc.drive import BldcDrive
from devices.jr3.bridge import Jr3Bridge
from devices.robot_axes.device import RobotAxes
from hil.clock import SteppedClock
from hil.worlds.impact_study import ImpactStudyWorld
from hil.worlds.machining import MachiningWorld


def bits(values) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=float).view(np.int64)


def scalar_rows(world, times) -> np.ndarray:
    return np.array([np.asarray(world(t), dtype=float) for t in times]).reshape(len(times), 6)


def impact_world() -> ImpactStudyWorld:
    clock = SteppedClock(1000)
    devices = [BldcDrive(2, clock), Jr3Bridge(32, clock)]
    return ImpactStudyWorld(devices, ImpactStudyWorld.parse("w.toml", {"surface_m": 0.01}))


def link_m(t_s: float) -> tuple[float, float]:
    """A strike: the link moves in at 0.4 m/s, 4 mm past the skin surface (10 mm) at 40 ms,
    and back (position, velocity)."""
    if t_s < 0.03:
        return 0.002 + 0.4 * t_s, 0.4
    if t_s < 0.05:
        return 0.014 - 0.4 * (t_s - 0.03) ** 2 / 0.04, -0.4 * (t_s - 0.03) / 0.02
    return max(0.0, 0.006 - 0.2 * (t_s - 0.05)), -0.2


def dummy_state(world: ImpactStudyWorld) -> tuple:
    dummy = world.dummy
    state = {k: v for k, v in vars(dummy).items() if k != "history"}
    return tuple(sorted(state.items())), list(dummy.history)


def test_the_impact_dummy_block_is_the_sample_by_sample_wrench_through_a_strike():
    """Cycles where the head samples before the drive's load input (the dummy advanced with
    the link extrapolated) and after it (the dummy ahead: its history), through contact."""
    block_world, scalar_world = impact_world(), impact_world()
    touched = 0
    for cycle in range(120):
        t0 = cycle * 1000
        times = [(t0 + 125 + k * 125) * 1e-6 for k in range(8)]
        drive_first = cycle % 3 == 0
        for world in (block_world, scalar_world):
            if drive_first:
                for k in range(1, 21):  # the drive's PWM steps, 50 us apart
                    world._load((t0 + 50 * k) * 1e-6, *link_m((t0 + 50 * k) * 1e-6))
        block = block_world.block(times)
        reference = scalar_rows(scalar_world, times)
        assert np.array_equal(bits(block), bits(reference)), f"cycle {cycle}"
        if not drive_first:
            for world in (block_world, scalar_world):
                for k in range(1, 21):
                    world._load((t0 + 50 * k) * 1e-6, *link_m((t0 + 50 * k) * 1e-6))
        assert dummy_state(block_world) == dummy_state(scalar_world), f"cycle {cycle}"
        touched += block[:, 2].max() > 0.0
    assert touched >= 5  # the contact was sampled (about 10 ms of it)


def machining_world(**params) -> MachiningWorld:
    clock = SteppedClock(4000)
    devices = [RobotAxes(7, clock), Jr3Bridge(32, clock)]
    table = {"robot_node": 7, "jr3_node": 32, **params}
    return MachiningWorld(devices, MachiningWorld.parse("w.toml", table))


def test_the_machining_block_is_the_sample_by_sample_wrench_cutting_and_pressing():
    """Cutting (the tool in the cutting plane, into the workpiece at 2 mm), and pressing in
    and out of the calibration block's face (lifted out of the plane)."""
    for params, face in (({"surface_mm": 2.0}, 0.0), ({"block_mm": 5.0}, 5.0)):
        block_world, scalar_world = machining_world(**params), machining_world(**params)
        for world in (block_world, scalar_world):
            world.tcp.reference_mm_s = 10.0
        loaded = 0
        for cycle in range(150):  # 0.6 s: into the cut (or pressed into the block)
            t0 = cycle * 4000
            times = [(t0 + 125 + k * 125) * 1e-6 for k in range(32)]
            normal = face + 0.3 * math.sin(cycle / 10.0)
            for world in (block_world, scalar_world):
                world.tcp.normal_mm = normal
            block = block_world.block(times)
            reference = scalar_rows(scalar_world, times)
            assert np.array_equal(bits(block), bits(reference)), (params, cycle)
            now = t0 + 4000
            assert block_world.truth(now) == scalar_world.truth(now)
            loaded += np.abs(block[:, :2]).max() > 0.0
        assert loaded > 20
