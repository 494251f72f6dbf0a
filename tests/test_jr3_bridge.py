"""The virtual JR3-to-CAN bridge on raw frames, in stepped time: every op code's reply, scaling
and byte order, the frame counter, sync and async streaming, the filter, zeroing, reset,
bootup, what is ignored, saturation, short frames, faults, determinism; and the sensor plant."""

import math
import struct

import numpy as np
import pytest

from devices.jr3.bridge import MIN_ASYNC_PERIOD_US, Jr3Bridge
from devices.plants.jr3_sensor import DEFAULT_COUPLING, Jr3Sensor, filter_cutoffs_hz
from hil.protocols import jr3_can as jr3
from tests.helpers import make_cell

NODE = 0x20
ACK, FORCES, MOMENTS, BOOTUP = 0x120, 0x620, 0x6A0, 0x720
INIT_US = 100_000
FS = np.array([200.0, 200.0, 400.0, 20.0, 20.0, 20.0])


def bridge_cell(node_ids=(NODE,), period_us=1000, **kwargs):
    return make_cell(
        node_ids,
        factory=lambda n, clk: Jr3Bridge(n, clk, **kwargs),
        period_us=period_us,
        host_nodes=False,
    )


def exact(**kwargs):
    """An ideal head: no cross-coupling, no noise, no mounting offset (counts are exact)."""
    return dict(coupling=np.eye(6), noise_counts=0.0, offset_wrench=(0.0,) * 6, **kwargs)


@pytest.fixture
def cell():
    made = bridge_cell(**exact())
    made.sync(INIT_US // 1000)  # past the power-on initialisation
    yield made
    made.close()


class Wrench:
    """A settable wrench source that records the times it is sampled at."""

    def __init__(self, value=(0.0,) * 6):
        self.value = np.array(value, dtype=float)
        self.calls: list[float] = []

    def __call__(self, t_s):
        self.calls.append(t_s)
        return self.value.copy()


def pairs(cell, since=0):
    """[(t_us, force counts, moment counts, counter)] of the pairs sent since a mark."""
    forces = cell.sent(FORCES, since)
    moments = cell.sent(MOMENTS, since)
    assert len(forces) == len(moments)
    out = []
    for f, m in zip(forces, moments):
        assert f.t_us == m.t_us
        fv, fc = jr3.decode_data(f.data)
        mv, mc = jr3.decode_data(m.data)
        assert fc == mc, "force and moment frames of a pair carry the same counter"
        out.append((f.t_us, fv, mv, fc))
    return out


def acks(cell, since=0):
    return [f.data for f in cell.sent(ACK, since)]


def command(cell, op, data=b"", node=NODE):
    mark = cell.mark()
    cell.send(op | node, data)
    return cell.sent(since=mark)


# --- power-on, bootup ----------------------------------------------------------------------
def test_bootup_has_no_data_and_comes_when_the_initialisation_is_done():
    made = bridge_cell(**exact())
    try:
        assert made.sent(BOOTUP) == []
        made.send(jr3.Op.GET_STATE | NODE)
        made.send(jr3.Op.GET_FS_FORCES | NODE)
        assert acks(made) == [b"\x01", b"\x01\x00\x00\x00\x00\x00\x00"]
        made.sync(INIT_US // 1000 - 1)
        assert made.sent(BOOTUP) == []
        made.sync(1)
        [bootup] = made.sent(BOOTUP)
        assert bootup.data == b"" and bootup.t_us == INIT_US
        made.sync(200)
        assert len(made.sent(BOOTUP)) == 1
        mark = made.mark()
        made.send(jr3.Op.GET_STATE | NODE)
        assert acks(made, mark) == [b"\x00"]
    finally:
        made.close()


def test_no_start_is_honoured_and_nothing_streams_during_the_initialisation():
    made = bridge_cell(**exact())
    try:
        made.send(jr3.Op.START_SYNC | NODE, b"\x00\x00")
        made.send(jr3.Op.START_ASYNC | NODE, bytes.fromhex("C80010270000"))
        assert acks(made) == [b"\x01", b"\x01"]
        made.sync(50)
        assert pairs(made) == []
        assert made.card.mode is None
    finally:
        made.close()


def test_init_time_zero_boots_at_power_on():
    made = bridge_cell(init_time_us=0, **exact())
    try:
        [bootup] = made.sent(BOOTUP)
        assert bootup.t_us == 0 and bootup.data == b""
    finally:
        made.close()


@pytest.mark.parametrize("node_id", [0, 128, -1])
def test_node_ids_are_1_to_127(node_id):
    with pytest.raises(ValueError):
        Jr3Bridge(node_id, None)


# --- every op code's reply ------------------------------------------------------------------
@pytest.mark.parametrize(
    "op, data",
    [
        (jr3.Op.START_SYNC, b"\x00\x00"),
        (jr3.Op.START_ASYNC, bytes.fromhex("C80010270000")),
        (jr3.Op.STOP, b""),
        (jr3.Op.ZERO_OFFSETS, b""),
        (jr3.Op.SET_FILTER, b"\x01\x04"),
        (jr3.Op.GET_STATE, b""),
    ],
)
def test_commands_are_acknowledged_with_one_state_byte(cell, op, data):
    replies = command(cell, op, data)
    assert [(f.can_id, f.data) for f in replies if f.can_id == ACK] == [(ACK, b"\x00")]
    assert replies[0].can_id == ACK, "the acknowledge comes first"


def test_reset_is_acknowledged_when_the_reinitialisation_is_done(cell):
    mark = cell.mark()
    assert command(cell, jr3.Op.RESET) == []
    cell.sync(INIT_US // 1000)
    assert acks(cell, mark) == [b"\x00"]


def test_full_scale_queries_reply_7_bytes_state_and_uint16_n_and_dnm(cell):
    [forces] = command(cell, jr3.Op.GET_FS_FORCES)
    [moments] = command(cell, jr3.Op.GET_FS_MOMENTS)
    assert forces.can_id == moments.can_id == ACK
    assert forces.data == bytes.fromhex("00C800C8009001")  # 200, 200, 400 N
    assert moments.data == bytes.fromhex("00C800C800C800")  # 200 dN.m = 20 N.m
    assert jr3.decode_ack(forces.data) == (jr3.State.READY, (200, 200, 400))


def test_full_scales_are_the_configured_ones():
    made = bridge_cell(
        init_time_us=0, full_scales_n=(100, 150, 300), full_scales_nm=(12.5, 8.0, 6.5), **exact()
    )
    try:
        assert command(made, jr3.Op.GET_FS_FORCES)[0].data == struct.pack("<B3H", 0, 100, 150, 300)
        assert command(made, jr3.Op.GET_FS_MOMENTS)[0].data == struct.pack("<B3H", 0, 125, 80, 65)
    finally:
        made.close()


def test_full_scales_must_be_whole_eeprom_units():
    with pytest.raises(ValueError):
        Jr3Bridge(NODE, None, full_scales_nm=(20.05, 20.0, 20.0))
    with pytest.raises(ValueError):
        Jr3Bridge(NODE, None, full_scales_n=(0, 200, 400))


# --- scaling, byte order, counter -------------------------------------------------------------
def test_a_known_wrench_gives_the_expected_counts_little_endian(cell):
    wrench = Wrench()
    cell.card.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE, b"\x00\x00")  # unfiltered
    cell.sync(2)
    wrench.value[:] = (50.0, -25.0, 100.0, 2.5, -1.0, 0.5)
    mark = cell.mark()
    cell.sync(1)
    forces, moments = cell.sent(FORCES, mark)[0].data, cell.sent(MOMENTS, mark)[0].data
    counter = pairs(cell, mark)[0][3]
    # 16384 counts = full scale: 50/200, -25/200, 100/400, 2.5/20, -1/20, 0.5/20
    assert forces == struct.pack("<hhhH", 4096, -2048, 4096, counter)
    assert moments == struct.pack("<hhhH", 2048, -819, 410, counter)  # -819.2, 409.6 rounded
    assert forces[:2] == b"\x00\x10" and moments[4:6] == b"\x9a\x01"
    si = jr3.counts_to_si((4096, -2048, 4096, 2048, -819, 410), (200, 200, 400), (200, 200, 200))
    assert si[:4] == pytest.approx([50.0, -25.0, 100.0, 2.5])


def test_the_default_head_cross_coupling_is_decoupled_to_within_a_count():
    made = bridge_cell(init_time_us=0, noise_counts=0.0, offset_wrench=(0.0,) * 6)
    try:
        wrench = Wrench()
        made.card.wrench_source = wrench
        made.send(jr3.Op.START_SYNC | NODE)
        made.sync(1)
        wrench.value[:] = (50.0, -25.0, 100.0, 2.5, -1.0, 0.5)
        mark = made.mark()
        made.sync(1)
        _, f, m, _ = pairs(made, mark)[0]
        ideal = np.array([4096, -2048, 4096, 2048, -819.2, 409.6])
        assert np.abs(np.array(f + m) - ideal).max() <= 1.5
        raw = made.card.sensor.raw
        assert abs(raw[0] - 4096) > 10, "the head's raw words are cross-coupled"
    finally:
        made.close()


def test_the_counter_counts_pairs_and_wraps_at_65536(cell):
    cell.send(jr3.Op.START_SYNC | NODE)
    mark = cell.mark()
    cell.sync(3)
    counters = [p[3] for p in pairs(cell, mark)]
    assert counters == [counters[0], counters[0] + 1, counters[0] + 2]
    cell.card.frame_counter = 65534
    mark = cell.mark()
    cell.sync(3)
    assert [p[3] for p in pairs(cell, mark)] == [65534, 65535, 0]


def test_the_counter_runs_on_across_stop_and_start(cell):
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(2)
    cell.send(jr3.Op.STOP | NODE)
    cell.sync(5)
    cell.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, 2000))
    cell.sync(4)
    assert [p[3] for p in pairs(cell)] == list(range(5))


# --- streaming --------------------------------------------------------------------------------
def test_sync_mode_sends_one_pair_per_sync_at_its_time(cell):
    assert command(cell, jr3.Op.START_SYNC, b"\x00\x00")[0].data == b"\x00"
    t0 = cell.clock.now_us
    mark = cell.mark()
    cell.sync(25)
    got = pairs(cell, mark)
    assert [p[0] for p in got] == [t0 + 1000 * k for k in range(1, 26)]
    assert [f.can_id for f in cell.sent(since=mark)][:2] == [FORCES, MOMENTS]


def test_readme_example_starts_async_10_ms_2_hz(cell):
    """`cansend can0 220#C80010270000`: async, 10 ms period, 2 Hz cut-off, node 0x20."""
    t0 = cell.clock.now_us
    mark = cell.mark()
    cell.send(0x220, bytes.fromhex("C80010270000"))
    assert [(f.can_id, f.data) for f in cell.sent(since=mark)][0] == (ACK, b"\x00")
    assert cell.card.cutoff_raw == 200 and cell.card.period_us == 10_000
    assert cell.card.alpha == pytest.approx(125e-6 / (125e-6 + 1 / (2 * math.pi * 2.0)))
    cell.sync(100)  # 100 cycles of 1 ms
    times = [p[0] for p in pairs(cell, mark)]
    assert times == [t0 + 10_000 * k for k in range(11)], "first pair at once, then every 10 ms"
    for k in range(10):  # exactly one pair per 10 cycles
        window = [t for t in times if t0 + 10_000 * k < t <= t0 + 10_000 * (k + 1)]
        assert len(window) == 1
    assert [p[3] for p in pairs(cell, mark)] == list(range(11))


def test_async_frames_due_between_syncs_carry_the_data_of_their_due_time(cell):
    t0 = cell.clock.now_us
    slope_n_per_s = 1000.0  # Fx ramps from 1 ms after the start: 1 N per ms = 81.92 counts

    def ramp(t_s):
        dt = t_s - t0 * 1e-6
        return [slope_n_per_s * max(0.0, dt - 0.001), 0, 0, 0, 0, 0]

    cell.card.wrench_source = ramp
    mark = cell.mark()
    cell.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, 2500))  # unfiltered, 2.5 ms
    cell.sync(10)
    got = pairs(cell, mark)
    due = [t0 + 2500 * k for k in range(5)]  # 0, 2.5, 5, 7.5, 10 ms
    sent_at = [t0, t0 + 3000, t0 + 5000, t0 + 8000, t0 + 10_000]  # the cycle that reaches each
    assert [p[0] for p in got] == sent_at
    expected = [0] + [
        jr3.saturate(slope_n_per_s * ((d - t0) * 1e-6 - 0.001) / 200 * 16384) for d in due[1:]
    ]
    assert [p[1][0] for p in got] == expected


@pytest.mark.parametrize(
    "period_us, cycle_us", [(10_000, 1000), (3000, 1000), (1000, 1000), (500, 1000), (7000, 2000)]
)
def test_async_periods_are_exact_in_stepped_time(period_us, cycle_us):
    made = bridge_cell(period_us=cycle_us, init_time_us=0, **exact())
    try:
        made.sync(1)
        t0 = made.clock.now_us
        made.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, period_us))
        made.sync(60)
        end = made.clock.now_us
        times = [p[0] for p in pairs(made)]
        due = range(t0, end + 1, period_us)
        assert times == [-(-d // cycle_us) * cycle_us for d in due]
    finally:
        made.close()


def test_start_async_while_async_keeps_the_schedule_and_changes_the_period(cell):
    t0 = cell.clock.now_us
    cell.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, 10_000))
    cell.sync(3)
    mark = cell.mark()
    cell.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, 4000))
    assert acks(cell, mark) == [b"\x00"] and pairs(cell, mark) == []
    cell.sync(20)
    assert [p[0] for p in pairs(cell, mark)] == [t0 + 10_000, t0 + 14_000, t0 + 18_000, t0 + 22_000]


def test_switching_from_async_to_sync_stops_the_period(cell):
    cell.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, 3000))
    cell.sync(2)
    mark = cell.mark()
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(10)
    t = [p[0] for p in pairs(cell, mark)]
    assert len(t) == 10 and t == sorted(set(t))


def test_stop_stops_streaming(cell):
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(3)
    assert command(cell, jr3.Op.STOP)[0].data == b"\x00"
    mark = cell.mark()
    cell.sync(20)
    assert pairs(cell, mark) == []
    cell.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, 5000))
    cell.send(jr3.Op.STOP | NODE)
    mark = cell.mark()
    cell.sync(20)
    assert pairs(cell, mark) == []


def test_short_start_async_reads_period_0_and_streams_at_the_bus_limited_floor(cell):
    mark = cell.mark()
    cell.send(jr3.Op.START_ASYNC | NODE, b"\xc8\x00")  # cut-off only: period reads 0
    assert acks(cell, mark) == [b"\x00"]
    assert cell.card.period_us == 0 and cell.card.cutoff_raw == 200
    cell.sync(4)
    times = [p[0] for p in pairs(cell, mark)]
    assert len(times) == 1 + 4 * 1000 // MIN_ASYNC_PERIOD_US


def test_short_frames_read_missing_fields_as_zero(cell):
    cell.send(jr3.Op.SET_FILTER | NODE, b"\x10\x27")
    assert cell.card.cutoff_raw == 10_000
    cell.send(jr3.Op.SET_FILTER | NODE, b"\x10")  # one byte: the cut-off reads 0 (unfiltered)
    assert cell.card.cutoff_raw == 0 and cell.card.alpha == 1.0
    cell.send(jr3.Op.START_ASYNC | NODE, bytes.fromhex("C800102700"))  # 5 bytes: period 0
    assert cell.card.cutoff_raw == 200 and cell.card.period_us == 0
    cell.send(jr3.Op.START_SYNC | NODE)
    assert cell.card.cutoff_raw == 0 and cell.card.mode == "sync"
    assert jr3.parse_period(bytes.fromhex("C80010270000")) == 10_000
    assert jr3.parse_cutoff(b"") == 0


def test_sync_is_only_exactly_0x080(cell):
    cell.send(jr3.Op.START_SYNC | NODE)
    mark = cell.mark()
    cell.send(0x080 | NODE)  # op 0x080 with our node ID: not SYNC, unsupported
    cell.send(0x081)
    assert cell.sent(since=mark) == []
    cell.sync(1)
    assert len(pairs(cell, mark)) == 1


# --- the bridge's filter, zeroing ---------------------------------------------------------------
@pytest.mark.parametrize("cutoff_raw", [0, 1000, 10_000, 200])
def test_the_step_response_follows_the_ema_per_sample(cell, cutoff_raw):
    wrench = Wrench()
    cell.card.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE, struct.pack("<H", cutoff_raw))
    cell.sync(3)
    wrench.value[2] = 200.0  # Fz: 8192 counts, from the next sample on (8 per cycle)
    mark = cell.mark()
    cell.sync(6)
    alpha = jr3.smoothing_factor(cutoff_raw)
    assert alpha == (
        1.0
        if cutoff_raw == 0
        else pytest.approx(125e-6 / (125e-6 + 1 / (2 * math.pi * cutoff_raw * 0.01)))
    )
    got = [p[1][2] for p in pairs(cell, mark)]
    expected = [jr3.saturate(8192 * (1 - (1 - alpha) ** (8 * k))) for k in range(1, 7)]
    assert got == expected


def test_set_filter_changes_the_cut_off_from_the_next_sample(cell):
    wrench = Wrench()
    cell.card.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(2)
    cell.send(jr3.Op.SET_FILTER | NODE, struct.pack("<H", 500))  # 5 Hz
    wrench.value[0] = 100.0
    mark = cell.mark()
    cell.sync(1)
    alpha = jr3.smoothing_factor(500)
    assert pairs(cell, mark)[0][1][0] == jr3.saturate(8192 * (1 - (1 - alpha) ** 8))


def test_start_zeroes_the_offsets_of_the_unloaded_head():
    made = bridge_cell(
        init_time_us=0,
        noise_counts=0.0,
        coupling=np.eye(6),
        offset_wrench=(2.0, -1.5, 4.0, 0.10, -0.05, 0.02),
    )
    try:
        wrench = Wrench((10.0, 0, 0, 0, 0, 0))
        made.card.wrench_source = wrench
        made.sync(2)
        made.send(jr3.Op.START_SYNC | NODE)  # unfiltered
        made.sync(3)
        assert [p[1] + p[2] for p in pairs(made)] == [(0,) * 6] * 3
        np.testing.assert_allclose(
            made.card.offset,
            made.card.sensor.counts_of((12.0, -1.5, 4.0, 0.10, -0.05, 0.02)),
            atol=0.5,
        )
        wrench.value[0] = 30.0
        mark = made.mark()
        made.sync(1)
        assert pairs(made, mark)[0][1] == (1638, 0, 0)  # the 20 N change: 20/200*16384 = 1638.4
    finally:
        made.close()


def test_zero_offsets_removes_the_current_load_from_the_next_sample(cell):
    wrench = Wrench()
    cell.card.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(1)
    wrench.value[:] = (20.0, 0, 0, 0, 0, -2.0)
    mark = cell.mark()
    cell.sync(1)
    assert pairs(cell, mark)[0][1][0] == 1638 and pairs(cell, mark)[0][2][2] == -1638
    assert command(cell, jr3.Op.ZERO_OFFSETS)[0].data == b"\x00"
    mark = cell.mark()
    cell.sync(1)
    assert pairs(cell, mark)[0][1:3] == ((0, 0, 0), (0, 0, 0))
    wrench.value[0] = 0.0
    mark = cell.mark()
    cell.sync(1)
    assert pairs(cell, mark)[0][1][0] == -1638


def test_the_first_pair_after_a_fresh_start_is_the_firmware_transient():
    """The firmware's new sensor thread filters one sample before it applies the zero."""
    made = bridge_cell(
        init_time_us=0,
        noise_counts=0.0,
        coupling=np.eye(6),
        offset_wrench=(0.0, 0.0, 40.0, 0, 0, 0),
    )
    try:
        made.sync(1)
        made.send(jr3.Op.START_SYNC | NODE, struct.pack("<H", 1000))  # 10 Hz
        made.sync(1)
        alpha = jr3.smoothing_factor(1000)
        fz0 = 1638  # the raw word of 40 N at 400 N full scale (1638.4 counts)
        expected = fz0 * alpha * (1 - alpha) ** 7  # one sample up, then 7 decaying towards 0
        assert pairs(made)[0][1][2] == jr3.saturate(expected)
    finally:
        made.close()


# --- reset ------------------------------------------------------------------------------------
def test_reset_stops_streaming_acks_not_initialised_meanwhile_then_ready(cell):
    cell.send(jr3.Op.START_ASYNC | NODE, struct.pack("<HI", 0, 2000))
    cell.sync(4)
    t_reset = cell.clock.now_us
    mark = cell.mark()
    cell.send(jr3.Op.RESET | NODE)
    assert cell.sent(since=mark) == [], "the reset is acknowledged once the sensor is ready"
    cell.sync(10)
    cell.send(jr3.Op.GET_STATE | NODE)
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.send(jr3.Op.GET_FS_MOMENTS | NODE)
    assert acks(cell, mark) == [b"\x01", b"\x01", b"\x01\xc8\x00\xc8\x00\xc8\x00"]
    cell.sync(INIT_US // 1000 - 10)
    assert pairs(cell, mark) == []
    reset_acks = [f for f in cell.sent(ACK, mark)][3:]
    assert [(f.t_us, f.data) for f in reset_acks] == [(t_reset + INIT_US, b"\x00")]
    assert cell.sent(BOOTUP, mark) == [], "no bootup after a reset"
    cell.sync(20)
    assert pairs(cell, mark) == [] and cell.card.mode is None
    assert command(cell, jr3.Op.START_SYNC)[0].data == b"\x00"
    cell.sync(1)
    assert len(pairs(cell, mark)) == 1


def test_a_reset_during_a_reset_restarts_it_and_both_are_acknowledged(cell):
    cell.send(jr3.Op.RESET | NODE)
    cell.sync(30)
    t_second = cell.clock.now_us
    cell.send(jr3.Op.RESET | NODE)
    cell.sync(INIT_US // 1000)
    assert [(f.t_us, f.data) for f in cell.sent(ACK)] == [(t_second + INIT_US, b"\x00")] * 2


# --- what the bridge ignores ---------------------------------------------------------------------
IGNORED = [
    jr3.Op.START_ASYNC | 0x21,
    jr3.Op.START_SYNC | 0x1F,
    jr3.Op.RESET | 0x21,
    jr3.Op.ZERO_OFFSETS | 0x7F,
    0x000 | NODE,
    0x080 | NODE,
    0x100 | NODE,
    0x600 | NODE,
    0x680 | NODE,
    0x700 | NODE,
    0x780 | NODE,
    0x000,
    0x7FF,
]


def test_other_node_ids_and_unsupported_op_codes_have_no_side_effects(cell):
    bridge = cell.card
    wrench = Wrench((10.0, 0, 0, 0, 0, 0))
    bridge.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE, struct.pack("<H", 500))
    cell.sync(2)

    def snapshot():
        return (
            bridge.mode,
            bridge.cutoff_raw,
            bridge.alpha,
            bridge.period_us,
            bridge.initialised,
            bridge.frame_counter,
            bridge._zero_pending,
            np.asarray(bridge.offset).tobytes(),
            np.asarray(bridge.filtered).tobytes(),
        )

    before = snapshot()
    mark = cell.mark()
    for can_id in IGNORED:
        cell.send(can_id, bytes.fromhex("C80010270000"))
        cell.send(can_id, b"")
    assert cell.sent(since=mark) == []
    assert snapshot() == before
    assert cell.side.dispatcher.handler_errors == []


def test_two_bridges_answer_only_their_own_node_id():
    made = bridge_cell(node_ids=(0x20, 0x21), init_time_us=0, **exact())
    try:
        mark = made.mark()
        made.send(jr3.Op.START_SYNC | 0x21)
        assert [f.can_id for f in made.sent(since=mark)] == [0x121]
        made.sync(2)
        assert {f.can_id for f in made.sent(since=mark)} == {0x121, 0x621, 0x6A1}
        assert made.cards[0x20].mode is None
    finally:
        made.close()


# --- saturation -----------------------------------------------------------------------------------
def test_loads_beyond_twice_the_full_scale_clip_at_int16(cell):
    wrench = Wrench()
    cell.card.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(1)
    wrench.value[:] = (600.0, -600.0, 600.0, 41.0, -39.0, 0.0)  # 3 FS, -3 FS, 1.5 FS, ...
    mark = cell.mark()
    cell.sync(1)
    _, forces, moments, _ = pairs(cell, mark)[0]
    assert forces == (32767, -32768, 24576)
    assert moments == (32767, -31949, 0)  # 41 N.m > 2 FS clips; -39 N.m = -31948.8 does not


def test_saturation_through_the_cross_coupled_head_stays_within_int16():
    made = bridge_cell(init_time_us=0, noise_counts=0.0, offset_wrench=(0.0,) * 6)
    try:
        wrench = Wrench()
        made.card.wrench_source = wrench
        made.send(jr3.Op.START_SYNC | NODE)
        made.sync(1)
        readings = []
        for load in (3.0, 4.0, -3.0, -5.0):
            wrench.value[0] = load * 200.0
            mark = made.mark()
            made.sync(1)
            readings.append(pairs(made, mark)[0][1][0])
            assert np.all(np.abs(made.card.sensor.raw) <= 32768)
        assert readings[0] > 30_000 and readings[1] > 30_000
        assert readings[2] < -30_000 and readings[3] < -30_000
    finally:
        made.close()


# --- faults ---------------------------------------------------------------------------------------
def test_a_disconnected_sensor_never_boots_and_acks_not_initialised():
    made = bridge_cell(**exact())
    try:
        made.card.inject("disconnect")
        made.sync(300)
        assert made.sent(BOOTUP) == []
        made.send(jr3.Op.START_SYNC | NODE)
        made.send(jr3.Op.GET_STATE | NODE)
        made.sync(5)
        assert acks(made) == [b"\x01", b"\x01"] and pairs(made) == []
    finally:
        made.close()


def test_disconnect_mid_run_stops_data_and_a_reset_after_reconnect_recovers(cell):
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(2)
    cell.card.inject("disconnect")
    mark = cell.mark()
    cell.sync(5)
    cell.send(jr3.Op.GET_STATE | NODE)
    cell.send(jr3.Op.RESET | NODE)  # the initialisation is held while disconnected
    cell.sync(300)
    assert pairs(cell, mark) == [] and acks(cell, mark) == [b"\x01"]
    cell.card.inject("reconnect")
    t = cell.clock.now_us
    cell.sync(INIT_US // 1000)
    assert [(f.t_us, f.data) for f in cell.sent(ACK, mark)][1:] == [(t + INIT_US, b"\x00")]
    assert cell.card.state == jr3.State.READY


def test_reconnect_without_reset_stays_not_initialised(cell):
    cell.card.inject("disconnect")
    cell.card.inject("reconnect")
    cell.sync(200)
    assert command(cell, jr3.Op.GET_STATE)[0].data == b"\x01"


def test_freeze_holds_the_values_while_the_counter_runs(cell):
    wrench = Wrench()
    cell.card.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(1)
    wrench.value[0] = 10.0
    cell.sync(1)
    cell.card.inject("freeze")
    wrench.value[0] = 50.0
    mark = cell.mark()
    cell.sync(3)
    got = pairs(cell, mark)
    assert [p[1][0] for p in got] == [819] * 3
    assert [p[3] for p in got] == [got[0][3] + k for k in range(3)]
    cell.card.inject("reconnect")
    mark = cell.mark()
    cell.sync(1)
    assert pairs(cell, mark)[0][1][0] == 4096


def test_unknown_faults_are_refused(cell):
    with pytest.raises(ValueError):
        cell.card.inject("melt")


# --- world state, determinism ---------------------------------------------------------------------
def test_world_state_has_the_truth_the_bridge_output_and_the_dsp_filters(cell):
    wrench = Wrench((10.0, 0, -20.0, 0.5, 0, 0))
    cell.card.wrench_source = wrench
    cell.send(jr3.Op.START_SYNC | NODE)
    cell.sync(1)
    wrench.value[0] = 30.0
    cell.sync(1000)  # 1 s: the 7.8 Hz filter has settled, the 0.49 Hz one not yet
    state = cell.card.world_state()
    assert state["true.fx_n"] == 30.0 and state["true.fz_n"] == -20.0
    assert state["bridge.fx_n"] == pytest.approx(20.0, abs=0.02)  # zeroed at 10 N
    assert state["jr3.filter0.fx_n"] == pytest.approx(30.0, abs=0.02)
    assert state["jr3.filter4.fx_n"] == pytest.approx(30.0, abs=0.02)
    assert 10.0 < state["jr3.filter6.fx_n"] < 30.0
    assert state["state"] == 0.0 and state["streaming"] == 1.0
    assert len([k for k in state if k.startswith("jr3.filter")]) == 42


def test_wrench_source_is_sampled_at_8_khz_on_the_clock_grid(cell):
    wrench = Wrench()
    cell.card.wrench_source = wrench
    cell.sync(3)
    assert len(wrench.calls) == 24
    assert all(round(t * 1e6) % 125 == 0 for t in wrench.calls)
    assert np.diff(np.round(np.array(wrench.calls) * 1e6)).tolist() == [125] * 23


def run_noisy(seed):
    made = bridge_cell(seed=seed, init_time_us=0)
    try:
        made.card.wrench_source = lambda t: [5 * math.sin(20 * t), 1, 2, 0.1, 0.2, 0.3]
        made.send(jr3.Op.START_ASYNC | NODE, bytes.fromhex("C80010270000"))
        made.sync(40)
        made.send(jr3.Op.START_SYNC | NODE, struct.pack("<H", 5000))
        made.sync(40)
        return [(f.t_us, f.can_id, f.data) for f in made.frames]
    finally:
        made.close()


def test_runs_are_deterministic_and_seeded():
    first, second = run_noisy(1), run_noisy(1)
    assert first == second
    assert first != run_noisy(2)
    assert len([f for f in first if f[1] == FORCES]) == 5 + 40


def test_describe_file_is_the_dbc():
    bridge = Jr3Bridge(NODE, None)
    assert bridge.describe_file() == jr3.dbc_path() and bridge.describe_file().exists()
    assert bridge.kind == "jr3_bridge" and bridge.protocol == "JR3-CAN bridge dialect"


# --- the sensor plant --------------------------------------------------------------------------
def test_dsp_filter_cascade_cut_offs():
    assert filter_cutoffs_hz() == pytest.approx((500, 125, 31.25, 7.8125, 1.953125, 0.48828125))


def test_exact_decoupling_gives_the_true_counts_and_an_error_gives_cross_talk():
    wrench = np.array([50.0, -20.0, 100.0, 2.0, -1.0, 0.5])
    exact_head = Jr3Sensor(FS, noise_counts=0.0)
    counts = exact_head.counts_of(wrench)
    np.testing.assert_allclose(exact_head.sample(wrench, 125e-6), counts, atol=1.5)
    np.testing.assert_allclose(exact_head.decoupling @ DEFAULT_COUPLING, np.eye(6), atol=1e-12)
    leaky = Jr3Sensor(FS, noise_counts=0.0, decoupling_error=0.01)
    only_fx = np.array([100.0, 0, 0, 0, 0, 0])
    got = leaky.sample(only_fx, 125e-6)
    assert got[0] == pytest.approx(8192, abs=1.5)
    np.testing.assert_allclose(got[1:], 81.92, atol=1.5)  # 1 % of Fx's counts on every axis


def test_sensor_noise_is_counts_rms_and_seeded():
    a = Jr3Sensor(FS, coupling=np.eye(6), noise_counts=3.0, rng=np.random.default_rng(5))
    b = Jr3Sensor(FS, coupling=np.eye(6), noise_counts=3.0, rng=np.random.default_rng(5))
    xs = np.array([a.sample(None, 125e-6) for _ in range(4000)])
    ys = np.array([b.sample(None, 125e-6) for _ in range(4000)])
    assert np.array_equal(xs, ys)
    assert xs.std() == pytest.approx(3.0, rel=0.05)


def test_dsp_filters_are_first_order_sections_in_cascade():
    head = Jr3Sensor(FS, coupling=np.eye(6), noise_counts=0.0)
    step = np.array([0, 0, 200.0, 0, 0, 0])
    head.sample(step, 125e-6)
    gain1 = -math.expm1(-2 * math.pi * 500 * 125e-6)
    assert head.filters[0][2] == 8192
    assert head.filters[1][2] == pytest.approx(8192 * gain1)
    gain2 = -math.expm1(-2 * math.pi * 125 * 125e-6)
    assert head.filters[2][2] == pytest.approx(8192 * gain1 * gain2)
    for _ in range(8000):  # 1 s
        head.sample(step, 125e-6)
    assert head.filter_si(5)[2] == pytest.approx(200.0, rel=1e-3)
    assert 150.0 < head.filter_si(6)[2] < 199.0
