"""The payload's block wrench (``PayloadSchedule.block`` / ``PayloadMotion.wrench_block``)
against the scalar reference (``wrench(t)``): bit for bit (the float64 bit patterns, so
signed zeros too) at every 8 kHz sample of the jr3_payload schedule, at and next to every
swing and push boundary, on adversarial payloads; and the JR3 bridge taking a cycle's
samples as one block gives the frames of the sample-by-sample source."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from devices.jr3.bridge import Jr3Bridge
from devices.plants.tool_payload import PayloadMotion, ToolPayload
from hil.protocols import jr3_can as jr3
from hil.worlds.jr3_payload import Jr3PayloadWorld, PayloadSchedule
from tests.helpers import make_cell

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "jr3_payload.toml"
NODE = 0x20


def scenario_params() -> dict:
    world = tomllib.loads(SCENARIO.read_text())["world"]
    world.setdefault("push", [])
    return Jr3PayloadWorld.parse(SCENARIO, world)


def bits(values) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=float).view(np.int64)


def scalar_rows(source, times) -> np.ndarray:
    return np.array([np.asarray(source(t), dtype=float) for t in times]).reshape(len(times), 6)


def edges(*instants) -> list[float]:
    """Each instant and the floats next to it."""
    out = []
    for t in instants:
        out += [math.nextafter(t, -math.inf), t, math.nextafter(t, math.inf)]
    return out


def test_the_block_is_the_scalar_wrench_bit_for_bit_at_every_sample_of_the_schedule():
    schedule = PayloadSchedule(scenario_params())
    for cycle in range(10_000):  # 10 s, as the bridge asks: 8 samples on the 125 us grid
        t_us = cycle * 1000
        times = (t_us + np.arange(8) * 125) * 1e-6
        block = schedule.block(times)
        reference = scalar_rows(schedule, [(t_us + k * 125) * 1e-6 for k in range(8)])
        assert np.array_equal(bits(block), bits(reference)), f"cycle {cycle}"


def test_the_block_is_the_scalar_wrench_at_and_next_to_every_boundary():
    params = scenario_params()
    schedule = PayloadSchedule(params)
    instants = [-1.0, 0.0] + [t for w in params["swing"] for t in w]
    instants += [t for p in params["push"] for t in (p["t_s"], p["until_s"])]
    times = edges(*instants)
    assert np.array_equal(bits(schedule.block(times)), bits(scalar_rows(schedule, times)))
    assert schedule.block([]).shape == (0, 6)


def test_adversarial_payloads_signed_zeros_overlaps_and_odd_block_sizes():
    """Negative and zero components (the sign of the zero products), overlapping pushes and
    swing windows (the first window wins), blocks of 1..40 instants, rest rows amid swings."""
    rng = np.random.default_rng(11)
    for case in range(40):
        com = rng.choice([-0.07, -0.0, 0.0, 0.03], 3) * rng.uniform(0.5, 1.5, 3)
        payload = ToolPayload(
            mass_kg=float(rng.uniform(0.1, 5.0)),
            centre_of_mass_m=tuple(com),
            inertia_kg_m2=tuple(rng.choice([0.0, 0.001, 0.004], 3)),
            tip_m=tuple(rng.choice([-0.2, -0.0, 0.0, 0.15], 3)),
            swing_amplitude_rad=float(rng.choice([0.0, 0.3, 2.5])),
            swing_frequency_hz=float(rng.choice([0.0, 0.5, 7.0])),
        )
        pushes = [
            (0.2, 0.5, (1.0, -2.0, 3.0)),
            (0.4, 0.45, (-5.0, 0.0, -0.0)),
            (0.6, 0.6000001, (0.0, 40.0, 0.0)),
        ][: case % 4]
        params = {
            "mass_kg": payload.mass_kg,
            "centre_of_mass_m": list(com),
            "tip_m": list(payload.tip_m),
            "swing_deg": math.degrees(payload.swing_amplitude_rad),
            "swing_hz": payload.swing_frequency_hz,
            "swing": [[0.1, 0.42], [0.3, 0.7], [0.9, 1.0]][: case % 3 + 1],
            "push": [{"t_s": a, "until_s": b, "force_n": list(f)} for a, b, f in pushes],
        }
        schedule = PayloadSchedule(params)
        motion = PayloadMotion(payload, pushes)
        n = int(rng.integers(1, 41))
        times = np.sort(rng.uniform(-0.1, 1.1, n)).tolist() + edges(0.1, 0.42, 0.5, 0.6)
        assert np.array_equal(bits(schedule.block(times)), bits(scalar_rows(schedule, times)))
        swings = [
            None if k % 3 == 0 else (math.nan if k % 3 == 1 else t - 0.05)
            for k, t in enumerate(times)
        ]
        reference = np.array(
            [motion.wrench(t, None if s is None or s != s else s) for t, s in zip(times, swings)]
        )
        assert np.array_equal(bits(motion.wrench_block(times, swings)), bits(reference))
        assert np.array_equal(
            bits(motion.wrench_block(times)), bits(np.array([motion.wrench(t) for t in times]))
        )


class Counting:
    """The schedule as a wrench source, counting how it is asked (with or without block)."""

    def __init__(self, schedule, offer_block: bool):
        self.schedule, self.scalar, self.blocks = schedule, 0, []
        if offer_block:
            self.block = self._block

    def __call__(self, t_s):
        self.scalar += 1
        return self.schedule.wrench(t_s)

    def _block(self, times_s):
        self.blocks.append(np.asarray(times_s).copy())
        return self.schedule.block(times_s)


def bridge_session(source):
    made = make_cell((NODE,), factory=lambda n, clk: Jr3Bridge(n, clk), host_nodes=False)
    try:
        made.card.wrench_source = source
        made.sync(101)
        made.send(jr3.Op.START_ASYNC | NODE, jr3.encode_start_async(50.0, 1000))
        made.sync(400)  # 0.1 .. 0.5 s: at rest, then into the first swing
        made.send(jr3.Op.STOP | NODE)
        made.sync(5)
        made.send(jr3.Op.START_SYNC | NODE, jr3.encode_start_sync(10.0))
        made.sync(300)
        frames = [(f.t_us, f.can_id, f.data) for f in made.frames if f.direction == "tx"]
        return frames, made.card.true_wrench.copy()
    finally:
        made.close()


def test_the_bridge_asks_for_a_cycles_samples_at_once_and_sends_the_same_frames():
    schedule = PayloadSchedule(scenario_params())
    one_by_one, at_once = Counting(schedule, False), Counting(schedule, True)
    frames, last = bridge_session(one_by_one)
    block_frames, block_last = bridge_session(at_once)
    assert len(frames) > 700
    assert block_frames == frames
    assert np.array_equal(bits(block_last), bits(last))
    assert at_once.scalar == 0 and one_by_one.scalar == 8 * len(at_once.blocks)
    first = at_once.blocks[200]
    assert len(first) == 8 and np.array_equal(np.diff(np.round(first * 1e6)), [125] * 7)


class BrokenBlock(Counting):
    """A block that raises once: the bridge retries that cycle one by one."""

    def _block(self, times_s):
        if not self.blocks:
            self.blocks.append(None)
            raise ZeroDivisionError("block bug")
        return super()._block(times_s)


def test_a_block_that_raises_is_retried_one_by_one():
    schedule = PayloadSchedule(scenario_params())
    frames, _ = bridge_session(Counting(schedule, False))
    broken = BrokenBlock(schedule, True)
    assert bridge_session(broken)[0] == frames
    assert broken.scalar == 8


def test_the_jr3_payload_world_offers_the_block():
    made = make_cell((NODE,), factory=lambda n, clk: Jr3Bridge(n, clk), host_nodes=False)
    try:
        world = Jr3PayloadWorld([made.card], scenario_params())
        assert made.card.wrench_source.block == world.schedule.block
        assert np.array_equal(made.card.wrench_source(1.0), world.schedule.wrench(1.0))
    finally:
        made.close()
