"""Tests of CANopen Safety SRDOs (hil/protocols/srdo.py, EN 50325-5 / CiA 304)."""

import pytest

from hil.protocols import srdo

from hil.protocols.crc import crc16_ccitt
from hil.protocols.srdo import (
    GFC_ID,
    SrdoConsumerMonitor,
    SrdoProducerSchedule,
    check_pair,
    comm_param_index,
    default_cob_ids,
    encode_pair,
    is_gfc,
    mapping_index,
    signature_bytes,
    srdo_signature,
)

STEP_US = 100  # stepped test clock
REFRESH_US = 10_000  # producer refresh time
SCT_US = 25_000  # consumer safeguard cycle time
SRVT_US = 2_000  # max normal -> inverted gap
GAP_US = 300  # healthy normal -> inverted gap (a few frame times at 500 kbit/s)
LENGTH = 3


# --- pair encoding -----------------------------------------------------------


def test_inverted_copy_is_bitwise_not_of_every_byte():
    normal, inverted = encode_pair(bytes([0x00, 0xFF, 0xA5, 0x01]))
    assert normal == bytes([0x00, 0xFF, 0xA5, 0x01])
    assert inverted == bytes([0xFF, 0x00, 0x5A, 0xFE])
    assert check_pair(normal, inverted)


def test_check_pair_rejects_one_flipped_bit_and_length_mismatch():
    normal, inverted = encode_pair(b"\x12\x34\x56")
    for byte in range(3):
        for bit in range(8):
            broken = bytearray(inverted)
            broken[byte] ^= 1 << bit
            assert not check_pair(normal, bytes(broken))
    assert not check_pair(normal, inverted[:-1])
    assert not check_pair(normal, normal)  # an uninverted copy is not a copy


def test_gfc_is_id_1_without_data():
    assert GFC_ID == 0x001
    assert is_gfc(0x001, b"")
    assert not is_gfc(0x001, b"\x00")
    assert not is_gfc(0x101, b"")


# --- COB-IDs and OD indices ---------------------------------------------------


def test_default_cob_ids_span_0x101_to_0x180():
    assert default_cob_ids(1, 1) == (0x101, 0x102)
    assert default_cob_ids(1, 64) == (0x17F, 0x180)
    for node in range(1, 65):
        normal, inverted = default_cob_ids(1, node)
        assert normal % 2 == 1 and inverted == normal + 1
        assert 0x101 <= normal < inverted <= 0x180


@pytest.mark.parametrize(("srdo", "node"), [(1, 0), (1, 65), (1, 127), (2, 1), (0, 1), (65, 1)])
def test_default_cob_ids_out_of_range_raise(srdo, node):
    with pytest.raises(ValueError):
        default_cob_ids(srdo, node)


def test_od_indices_per_srdo_number():
    assert comm_param_index(1) == 0x1301 and mapping_index(1) == 0x1381
    assert comm_param_index(64) == 0x1340 and mapping_index(64) == 0x13C0
    with pytest.raises(ValueError):
        comm_param_index(65)


# --- stepped-clock harness ----------------------------------------------------


def healthy_events(t_end_us, start_us=0):
    """(t_us, normal, data) of a correct producer: pairs every REFRESH_US, copy GAP_US later."""
    schedule = SrdoProducerSchedule(REFRESH_US, start_us)
    events = []
    k = 0
    for t_us in range(start_us, t_end_us, STEP_US):
        if schedule.due(t_us):
            normal, inverted = encode_pair(bytes([k & 0xFF, (7 * k) & 0xFF, 0x5A]))
            events += [(t_us, True, normal), (t_us + GAP_US, False, inverted)]
            schedule.sent(t_us)
            k += 1
    return events


def run(monitor, events, t_end_us, start_us=0, gfc_at_us=None):
    """Deliver events in time order and poll every STEP_US; return when safe state began."""
    pending = sorted(events, key=lambda e: e[0])
    i = 0
    for t_us in range(start_us, t_end_us + 1, STEP_US):
        while i < len(pending) and pending[i][0] <= t_us:
            ev_t, normal, data = pending[i]
            monitor.on_frame(ev_t, normal, data)
            i += 1
        if gfc_at_us is not None and t_us == gfc_at_us:
            monitor.on_gfc(t_us)
        monitor.poll(t_us)
    return monitor.safe_since_us


def new_monitor(start_us=0):
    return SrdoConsumerMonitor(SCT_US, SRVT_US, LENGTH, start_us=start_us)


def replace(events, index, normal=None, data=None, t_us=None):
    t0, n0, d0 = events[index]
    events[index] = (
        t0 if t_us is None else t_us,
        n0 if normal is None else normal,
        d0 if data is None else data,
    )


# --- consumer: healthy stream -------------------------------------------------


def test_correct_stream_stays_valid_for_ten_seconds():
    t_end_us = 10_000_000
    events = healthy_events(t_end_us)
    monitor = new_monitor()
    assert run(monitor, events, t_end_us) is None
    assert not monitor.safe_state and monitor.reason == "ok"
    assert monitor.valid_pairs == t_end_us // REFRESH_US
    assert monitor.data == events[-2][2]


def test_no_data_before_first_pair():
    monitor = new_monitor()
    monitor.poll(SCT_US - 1)
    assert not monitor.safe_state and monitor.reason == "not_started" and monitor.data is None


def test_a_timer_check_at_exactly_sct_is_the_safe_state_a_frame_then_is_in_time():
    timer = new_monitor()
    timer.poll(SCT_US)  # the SCT has fully elapsed with no pair
    assert timer.safe_state and timer.reason == "sct_expired"
    normal, inverted = encode_pair(b"abc")
    frame_first = new_monitor()
    frame_first.on_frame(SCT_US - 100, True, normal)
    frame_first.on_frame(SCT_US, False, inverted)  # handled before the timer at that instant
    frame_first.poll(SCT_US)
    assert not frame_first.safe_state


def test_deadlines_are_inclusive_to_the_microsecond():
    normal, inverted = encode_pair(b"abc")
    on_time = new_monitor()
    on_time.on_frame(SCT_US - SRVT_US, True, normal)
    on_time.on_frame(SCT_US, False, inverted)  # exactly SRVT after normal, exactly SCT after start
    assert not on_time.safe_state and on_time.valid_pairs == 1

    late_copy = new_monitor()
    late_copy.on_frame(1_000, True, normal)
    late_copy.on_frame(1_000 + SRVT_US + 1, False, inverted)
    assert late_copy.safe_state and late_copy.reason == "srvt_exceeded"

    late_pair = new_monitor()
    late_pair.on_frame(SCT_US - 500, True, normal)
    late_pair.on_frame(SCT_US + 1, False, inverted)
    assert late_pair.safe_state and late_pair.reason == "sct_expired"


# --- consumer: each fault reaches the safe state within one SCT ---------------

FAULT_PAIR = 5  # index of the pair the fault is injected into
T_END_US = 200_000


def test_inverted_copy_wrong_by_one_bit():
    events = healthy_events(T_END_US)
    t_fault, _, inverted = events[2 * FAULT_PAIR + 1]
    replace(events, 2 * FAULT_PAIR + 1, data=bytes([inverted[0] ^ 0x10]) + inverted[1:])
    monitor = new_monitor()
    safe_us = run(monitor, events, T_END_US)
    assert monitor.reason == "inverse_mismatch"
    assert 0 <= safe_us - t_fault <= SCT_US
    assert monitor.valid_pairs == FAULT_PAIR
    assert monitor.data == events[2 * FAULT_PAIR - 2][2]  # last good payload kept


def test_second_frame_later_than_srvt():
    events = healthy_events(T_END_US)
    t_normal = events[2 * FAULT_PAIR][0]
    replace(events, 2 * FAULT_PAIR + 1, t_us=t_normal + SRVT_US + 5 * STEP_US)
    monitor = new_monitor()
    safe_us = run(monitor, events, T_END_US)
    assert monitor.reason == "srvt_exceeded"
    deadline_us = t_normal + SRVT_US
    assert (
        deadline_us < safe_us <= deadline_us + STEP_US
    )  # caught by the first poll past the deadline
    assert safe_us - deadline_us <= SCT_US


def test_no_srdo_for_longer_than_sct():
    events = [e for e in healthy_events(T_END_US) if e[0] < 50_000]
    last_pair_done_us = events[-1][0]
    first_missing_us = events[-2][0] + REFRESH_US
    monitor = new_monitor()
    safe_us = run(monitor, events, T_END_US)
    assert monitor.reason == "sct_expired"
    assert safe_us == last_pair_done_us + SCT_US  # the poll at which the SCT has elapsed
    assert safe_us - first_missing_us <= SCT_US


def test_sct_runs_from_start_when_nothing_ever_arrives():
    monitor = new_monitor(start_us=40_000)
    safe_us = run(monitor, [], T_END_US, start_us=40_000)
    assert monitor.reason == "sct_expired"
    assert safe_us == 40_000 + SCT_US


@pytest.mark.parametrize("which", [0, 1], ids=["short_normal", "short_inverted"])
def test_short_frame(which):
    events = healthy_events(T_END_US)
    t_fault, _, data = events[2 * FAULT_PAIR + which]
    replace(events, 2 * FAULT_PAIR + which, data=data[:-1])
    monitor = new_monitor()
    safe_us = run(monitor, events, T_END_US)
    assert monitor.reason == "wrong_length"
    assert 0 <= safe_us - t_fault <= SCT_US


def test_gfc_enters_safe_state_at_once():
    events = healthy_events(T_END_US)
    monitor = new_monitor()
    safe_us = run(monitor, events, T_END_US, gfc_at_us=63_400)
    assert monitor.reason == "gfc" and safe_us == 63_400


def test_inverted_without_normal_and_double_normal_are_faults():
    normal, inverted = encode_pair(b"xyz")
    orphan = new_monitor()
    orphan.on_frame(1_000, False, inverted)
    assert orphan.safe_state and orphan.reason == "unexpected_inverted"

    doubled = new_monitor()
    doubled.on_frame(1_000, True, normal)
    doubled.on_frame(1_200, True, normal)
    assert doubled.safe_state and doubled.reason == "duplicate_normal"


def test_safe_state_is_latched_until_reset():
    events = healthy_events(T_END_US)
    replace(events, 2 * FAULT_PAIR + 1, data=events[2 * FAULT_PAIR][2])  # copy not inverted
    monitor = new_monitor()
    safe_us = run(monitor, events, T_END_US)  # stream goes on healthy for 140 ms
    assert monitor.safe_state and monitor.reason == "inverse_mismatch"
    assert monitor.safe_since_us == safe_us and monitor.valid_pairs == FAULT_PAIR
    monitor.on_gfc(T_END_US)
    assert monitor.reason == "inverse_mismatch"  # first cause kept

    monitor.reset(T_END_US)
    assert not monitor.safe_state and monitor.reason == "not_started"
    assert monitor.data is None and monitor.valid_pairs == 0
    later = healthy_events(T_END_US + 100_000, start_us=T_END_US)
    assert run(monitor, later, T_END_US + 100_000, start_us=T_END_US) is None
    assert monitor.reason == "ok" and monitor.valid_pairs == 10


def test_time_going_backwards_is_a_caller_error():
    monitor = new_monitor()
    monitor.poll(5_000)
    with pytest.raises(ValueError):
        monitor.poll(4_999)


# --- producer schedule --------------------------------------------------------


def sends(schedule, t_end_us, step_us, stalled_until_us=0):
    out = []
    for t_us in range(0, t_end_us, step_us):
        if t_us >= stalled_until_us and schedule.due(t_us):
            out.append(t_us)
            schedule.sent(t_us)
    return out


def test_producer_is_exact_on_a_stepped_clock():
    assert sends(SrdoProducerSchedule(REFRESH_US), 1_000_000, 1_000) == list(
        range(0, 1_000_000, REFRESH_US)
    )


def test_producer_with_non_dividing_step_keeps_the_grid():
    times = sends(SrdoProducerSchedule(REFRESH_US), 1_000_000, 3_000)
    assert len(times) == 100  # one per grid interval, none lost, none doubled
    assert all(REFRESH_US - 3_000 < b - a < REFRESH_US + 3_000 for a, b in zip(times, times[1:]))


def test_producer_does_not_burst_after_a_stall():
    times = sends(SrdoProducerSchedule(REFRESH_US), 100_000, 1_000, stalled_until_us=55_000)
    # the six cycles missed during the stall are dropped, not sent back-to-back
    assert times == [55_000, 60_000, 70_000, 80_000, 90_000]


# --- configuration signature (0x13FF) ----------------------------------------

EXAMPLE_COMM = {
    "direction": 1,
    "cycle_time_ms": 25,
    "srvt_ms": 20,
    "transmission_type": 254,
    "cob_id_1": 0x101,
    "cob_id_2": 0x102,
}
# normal 6200h:01 (8 bit), inverted copy from 2200h:01 (8 bit)
EXAMPLE_MAPPING = [0x62000108, 0x22000108]
EXAMPLE_STREAM = bytes.fromhex(
    "01"  # direction
    "1900"  # 25 ms, little-endian
    "14"  # SRVT 20 ms
    "01010000"  # COB-ID 1 = 0x101
    "02010000"  # COB-ID 2 = 0x102
    "02"  # two mapping entries
    "01"
    "08010062"  # sub 1: 0x62000108
    "02"
    "08010022"  # sub 2: 0x22000108
)


def bitwise_crc16_xmodem(data: bytes) -> int:
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_signature_byte_stream_and_pinned_value():
    assert signature_bytes(EXAMPLE_COMM, EXAMPLE_MAPPING) == EXAMPLE_STREAM
    assert (
        srdo_signature(EXAMPLE_COMM, EXAMPLE_MAPPING)
        == bitwise_crc16_xmodem(EXAMPLE_STREAM)
        == 0xC9ED
    )


def test_crc_is_the_xmodem_variant_canopennode_uses():
    assert crc16_ccitt(b"123456789") == 0x31C3  # CRC-16/XMODEM check value


def test_signature_accepts_sub_indices_as_keys():
    by_sub = {1: 1, 2: 25, 3: 20, 4: 254, 5: 0x101, 6: 0x102}
    assert srdo_signature(by_sub, EXAMPLE_MAPPING) == 0xC9ED


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("direction", 2),
        ("cycle_time_ms", 26),
        ("srvt_ms", 21),
        ("cob_id_1", 0x103),
        ("cob_id_2", 0x104),
    ],
)
def test_signature_changes_with_every_parameter(key, value):
    assert srdo_signature({**EXAMPLE_COMM, key: value}, EXAMPLE_MAPPING) != 0xC9ED


def test_signature_changes_with_every_mapping_entry_and_order():
    for i in range(len(EXAMPLE_MAPPING)):
        for bit in range(32):
            mapping = list(EXAMPLE_MAPPING)
            mapping[i] ^= 1 << bit
            assert srdo_signature(EXAMPLE_COMM, mapping) != 0xC9ED
    assert srdo_signature(EXAMPLE_COMM, EXAMPLE_MAPPING[::-1]) != 0xC9ED
    assert srdo_signature(EXAMPLE_COMM, EXAMPLE_MAPPING + [0x62000208, 0x22000208]) != 0xC9ED


def test_transmission_type_is_not_hashed_but_must_be_254():
    without = {k: v for k, v in EXAMPLE_COMM.items() if k != "transmission_type"}
    assert srdo_signature(without, EXAMPLE_MAPPING) == 0xC9ED
    with pytest.raises(ValueError):
        srdo_signature({**EXAMPLE_COMM, "transmission_type": 255}, EXAMPLE_MAPPING)


@pytest.mark.parametrize(
    ("comm", "mapping"),
    [
        ({**EXAMPLE_COMM, "srvt_ms": 256}, EXAMPLE_MAPPING),  # SRVT is UNSIGNED8
        ({**EXAMPLE_COMM, "cycle_time_ms": 70_000}, EXAMPLE_MAPPING),  # SCT is UNSIGNED16
        ({k: v for k, v in EXAMPLE_COMM.items() if k != "cob_id_2"}, EXAMPLE_MAPPING),
        (EXAMPLE_COMM, EXAMPLE_MAPPING[:1]),  # odd count: a normal entry without its inverse
    ],
)
def test_signature_rejects_malformed_configuration(comm, mapping):
    with pytest.raises(ValueError):
        srdo_signature(comm, mapping)


def test_pair_encoding_and_check_are_the_byte_by_byte_forms():
    """``encode_pair``/``check_pair`` (one ``bytes.translate``) give what the byte-by-byte
    reference forms give: every byte value, every classic length, pairs that differ in one
    bit or in length, bytearray and memoryview inputs."""
    import random

    rng = random.Random(7)
    payloads = [bytes(range(k, k + 8)) for k in range(0, 256, 8)] + [b""]
    payloads += [bytes(rng.randrange(256) for _ in range(rng.randrange(9))) for _ in range(400)]
    for normal in payloads:
        pair = srdo.encode_pair(normal)
        assert pair == srdo.encode_pair_reference(normal)
        assert srdo.encode_pair(bytearray(normal)) == pair
        inverted = pair[1]
        candidates = [inverted, bytearray(inverted), memoryview(inverted), inverted[:-1], normal]
        candidates += [inverted + b"\xff", b"\x00" + inverted]
        if inverted:
            k = rng.randrange(len(inverted))
            flipped = bytearray(inverted)
            flipped[k] ^= 1 << rng.randrange(8)
            candidates.append(bytes(flipped))
        for other in candidates:
            assert srdo.check_pair(normal, other) == srdo.check_pair_reference(normal, other)
            assert srdo.check_pair(bytearray(normal), other) == srdo.check_pair_reference(
                normal, other
            )
        assert srdo.check_pair(normal, inverted)
