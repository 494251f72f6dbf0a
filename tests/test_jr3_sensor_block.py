"""The JR3 head and bridge stepped a block of samples at a time, against the sample-by-sample
reference on the same inputs: the head's raw words, the decoupled counts and the bridge's
filter bit for bit, the DSP cascade within rounding (and independent of how the samples were
blocked and of when it is read), and every frame of a scripted session equal."""

import math

import numpy as np
import pytest

from devices.jr3.bridge import Jr3Bridge, _Jr3BridgeReference
from devices.plants.jr3_sensor import Jr3Sensor, _Jr3SensorReference
from hil.protocols import jr3_can as jr3
from tests.helpers import make_cell

FS = [200.0, 200.0, 400.0, 20.0, 20.0, 20.0]
OFFSET = [2.0, -1.5, 4.0, 0.10, -0.05, 0.02]
NODE = 0x20
BOUND_COUNTS = 1e-9
"""The deferred cascade against section by section: rounding only (seen: 3e-11 counts at 3e4
counts)."""


def pair_of_heads(**kwargs):
    return (
        Jr3Sensor(FS, rng=np.random.default_rng(3), offset_wrench=OFFSET, **kwargs),
        _Jr3SensorReference(FS, rng=np.random.default_rng(3), offset_wrench=OFFSET, **kwargs),
    )


@pytest.mark.parametrize(
    "kwargs", [{}, {"decoupling_error": 0.05}, {"coupling": np.eye(6)}, {"noise_counts": 0.0}]
)
def test_a_block_of_samples_gives_the_references_raw_words_and_counts_within_rounding(kwargs):
    fast, reference = pair_of_heads(**kwargs)
    inputs = np.random.default_rng(7)
    filtered_fast = filtered_ref = np.zeros(6)
    offset = np.array([10.0, -20.0, 5.0, 0.0, 3.0, -1.0])
    clipped = 0
    for block in range(600):
        n = 8 if block % 5 else int(inputs.integers(1, 25))
        scale = 3.0 if block % 3 == 0 else 0.5  # every third block saturates some words
        wrenches = inputs.standard_normal((n, 6)) * np.array(FS) * scale
        alpha = (None, 1.0, 0.0377, 0.5)[block % 4]
        if alpha is None:
            assert fast.sample_block(wrenches, 125e-6) is None
            reference.sample_block(wrenches, 125e-6)
        else:
            filtered_fast = fast.sample_block(wrenches, 125e-6, (alpha, filtered_fast, offset))
            filtered_ref = reference.sample_block(wrenches, 125e-6, (alpha, filtered_ref, offset))
            assert np.array_equal(filtered_fast, filtered_ref)
        assert np.array_equal(fast.raw, reference.raw)
        assert np.array_equal(fast.decoupled, reference.decoupled)
        for k in range(7):
            np.testing.assert_allclose(
                fast.filters[k], reference.filters[k], rtol=0, atol=BOUND_COUNTS
            )
        clipped += np.abs(reference.raw).max() >= 32767
    assert clipped > 10  # the saturation was exercised


def test_the_cascade_does_not_depend_on_the_blocks_nor_on_reading_it():
    """The same 3000 samples in blocks of 8, in uneven blocks read after each, and in one
    block: the same cascade bits (it runs every whole 512 samples, a read runs the rest on a
    copy), within rounding of the reference."""
    wrenches = np.random.default_rng(5).standard_normal((3000, 6)) * np.array(FS) * 0.5
    heads = [pair_of_heads()[0] for _ in range(3)]
    reference = pair_of_heads()[1]
    for start in range(0, 3000, 8):
        heads[0].sample_block(wrenches[start : start + 8], 125e-6)
    start, sizes = 0, iter(np.random.default_rng(6).integers(1, 90, 200))
    while start < 3000:
        size = int(next(sizes))
        heads[1].sample_block(wrenches[start : start + size], 125e-6)
        heads[1].filters  # read between blocks
        start += size
    heads[2].sample_block(wrenches, 125e-6)
    reference.sample_block(wrenches, 125e-6)
    for k in range(7):
        assert np.array_equal(heads[0].filters[k], heads[1].filters[k])
        assert np.array_equal(heads[0].filters[k], heads[2].filters[k])
        np.testing.assert_allclose(
            heads[0].filters[k], reference.filters[k], rtol=0, atol=BOUND_COUNTS
        )


def test_one_noise_draw_per_block_is_the_stream_of_one_draw_per_sample():
    fast, reference = pair_of_heads()
    fast.sample_block(np.zeros((8, 6)), 125e-6)
    for _ in range(8):
        reference.sample(None, 125e-6)
    assert fast.rng.standard_normal() == reference.rng.standard_normal()


def test_the_cascade_keeps_its_cut_offs_block_by_block():
    """Filter 3 (31.25 Hz, behind 500 and 125 Hz) on a 31.25 Hz sine: the three sections'
    gain and phase, from 1 ms blocks as from single samples."""
    head = Jr3Sensor(FS, coupling=np.eye(6), noise_counts=0.0, offset_wrench=[0.0] * 6)
    f_hz, dt = 31.25, 125e-6
    outputs = []
    for cycle in range(800):  # 0.8 s
        t = (cycle * 8 + np.arange(1, 9)) * dt
        wrench = np.zeros((8, 6))
        wrench[:, 2] = 200.0 * np.sin(2 * math.pi * f_hz * t)
        head.sample_block(wrench, dt)
        outputs.append(head.filters[3][2])
    tail = np.array(outputs[400:])
    expected = 8192.0
    for fc in (500.0, 125.0, 31.25):
        expected /= math.hypot(1.0, f_hz / fc)
    assert tail.max() == pytest.approx(expected, rel=0.01)


# --- the bridge --------------------------------------------------------------------------------
def wrench_at(t_s):
    """Swings, a push beyond twice the full scale (the words clip), moments."""
    push = 450.0 if 0.30 <= t_s < 0.32 else 0.0
    return (
        30.0 * math.sin(7.0 * t_s) + push,
        -12.0 * math.cos(3.0 * t_s),
        50.0 + push,
        1.5 * math.sin(11.0 * t_s),
        -0.8,
        0.3 * math.cos(5.0 * t_s),
    )


def run_session(cls):
    made = make_cell((NODE,), factory=lambda n, clk: cls(n, clk), host_nodes=False)
    try:
        made.card.wrench_source = wrench_at
        made.sync(101)  # bootup
        made.send(jr3.Op.START_ASYNC | NODE, jr3.encode_start_async(50.0, 1000))
        made.sync(120)
        made.send(jr3.Op.SET_FILTER | NODE, jr3.encode_set_filter(10.0))
        made.sync(50)
        made.send(jr3.Op.START_ASYNC | NODE, jr3.encode_start_async(50.0, 375))  # off the grid
        made.sync(80)
        made.send(jr3.Op.ZERO_OFFSETS | NODE)
        made.sync(30)
        made.send(jr3.Op.STOP | NODE)
        made.sync(10)
        made.send(jr3.Op.START_SYNC | NODE, jr3.encode_start_sync(0.0))
        made.sync(40)
        made.card.inject("freeze")
        made.sync(5)
        made.card.inject("reconnect")
        made.send(jr3.Op.START_SYNC | NODE, jr3.encode_start_sync(25.0))
        made.sync(60)
        frames = [(f.t_us, f.can_id, f.data) for f in made.frames if f.direction == "tx"]
        return frames, made.card.world_state()
    finally:
        made.close()


def test_the_bridge_sends_the_references_frames_and_world_state():
    frames, state = run_session(Jr3Bridge)
    ref_frames, ref_state = run_session(_Jr3BridgeReference)
    assert len(frames) > 900
    assert frames == ref_frames
    assert state.keys() == ref_state.keys()
    for key, value in state.items():
        assert value == pytest.approx(ref_state[key], rel=0, abs=1e-9), key


class FailingAt:
    """A world whose wrench raises at one time (a bug in the world), once."""

    def __init__(self, t_fail_s):
        self.t_fail_s, self.failed = t_fail_s, False

    def __call__(self, t_s):
        if not self.failed and t_s >= self.t_fail_s:
            self.failed = True
            raise ZeroDivisionError("world bug")
        return wrench_at(t_s)


def test_a_source_that_raises_mid_block_takes_the_samples_before_it_as_the_reference():
    results = []
    for cls in (Jr3Bridge, _Jr3BridgeReference):
        made = make_cell((NODE,), factory=lambda n, clk: cls(n, clk), host_nodes=False)
        try:
            made.card.wrench_source = FailingAt(0.1504)  # the 4th sample of a cycle
            made.sync(101)
            made.send(jr3.Op.START_SYNC | NODE)
            made.sync(100)
            results.append(
                (
                    [(f.t_us, f.can_id, f.data) for f in made.frames if f.direction == "tx"],
                    made.card.reboots,
                    made.card.sensor.rng.standard_normal(),
                )
            )
        finally:
            made.close()
    assert results[0][1] == 1
    assert results[0] == results[1]
