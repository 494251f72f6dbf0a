"""The cell_safety world's push at the drives and the JR3 (``hil.worlds.cell_safety``):
each drive's load is its axis's component of ``_push_n(t)``, and the JR3 source's
``block(times_s)`` (a cycle's head samples at once, the zero push's row outside every
contact) gives the rows of asking it sample by sample; bit for bit."""

from __future__ import annotations

import random

import numpy as np

from devices.bldc.drive import BldcDrive
from devices.jr3.bridge import Jr3Bridge
from devices.safety_plc.plc import SafetyPlc
from hil.clock import SteppedClock
from hil.worlds.cell_safety import CellSafetyWorld


def world(direction_deg: float) -> CellSafetyWorld:
    clock = SteppedClock(4000)
    devices = [SafetyPlc(1, clock), BldcDrive(2, clock), BldcDrive(3, clock), Jr3Bridge(32, clock)]
    table = {
        "contact_direction_deg": direction_deg,
        "path": [[0.0, 0.5]],  # within reach: the contacts push
        "contact": [
            {"t_s": 0.5, "force_n": 25.0, "rise_s": 0.2, "hold_s": 0.3},
            {"t_s": 1.6, "force_n": 8.0, "rise_s": 0.0, "hold_s": 0.01, "fall_s": 0.0},
        ],
    }
    return CellSafetyWorld(devices, CellSafetyWorld.parse("w.toml", table))


def bits(values) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=float).view(np.int64)


def test_the_push_block_is_the_sample_by_sample_wrench():
    rng = random.Random(3)
    for direction in (180.0, 0.0, 37.0, -90.0):
        source = world(direction).jr3.wrench_source
        blocks = []
        for cycle in range(600):  # 4 ms cycles over both contacts, 32 head samples each
            t0 = cycle * 4000
            blocks.append([(t0 + 125 + k * 125) * 1e-6 for k in range(32)])
        for _ in range(300):  # any order, any length (also beyond the zero rows kept)
            n = rng.randrange(0, 90)
            blocks.append([rng.uniform(0.0, 2.0) for _ in range(n)])
        blocks.append(np.array([[0.49], [0.51]]))  # an array, not a list
        met = 0
        for times in blocks:
            flat = np.asarray(times, dtype=float).reshape(-1).tolist()
            rows = np.array([source(t) for t in flat], dtype=float).reshape(len(flat), 6)
            block = source.block(times)
            assert block.shape == rows.shape
            assert np.array_equal(bits(block), bits(rows)), (direction, flat[:2])
            met += bool(np.any(rows[:, :2] != 0.0))
        assert met > 50  # blocks in contact were compared too


def test_the_drive_loads_are_the_push_along_each_axis():
    """Each drive's load is, bit for bit, its axis's component of ``_push_n(t)``."""
    rng = random.Random(4)
    for direction in (180.0, 0.0, 37.0, -90.0):
        w = world(direction)
        cx, cy = w.push_direction
        times = [k * 125e-6 for k in range(16000)] + [rng.uniform(0.0, 2.0) for _ in range(2000)]
        pushed = 0
        for t in times:
            push = w._push_n(t)
            assert w.x.load(t, 0.0, 0.0).hex() == (cx * push).hex()
            assert w.y.load(t, 0.0, 0.0).hex() == (cy * push).hex()
            pushed += push != 0.0
        assert pushed > 1000
