"""Random frames into a device side: nothing raises, every node stays in a valid state.

Three stepper cards (nodes 4, 5, 6) on one in-process bus receive random
traffic: any CAN-ID 0..0x7FF with emphasis on every function code for node
IDs 0, 4, 5, 6 and 127, any DLC 0..8 and data, interleaved with SYNC bursts
(which move device time), plus frames aimed at what matters (NMT commands,
SDO requests on real objects, controlwords and targets by RPDO, injected
driver alarms, a bring-up macro: NMT start and enable operation on all
axes). Properties:

- the dispatcher records no handler error (no device raised);
- every node's NMT state is an ``NmtState``; every axis's statusword (stored
  and freshly computed) decodes to a CiA 402 ``State``;
- every stored value still encodes as its data type (an upload cannot fail)
  and lies within its EDS limits;
- an SDO request outside a block download is answered exactly once (never
  for a client abort), and an aborted download changes nothing;
- a frame tap (recorder) that raises is recorded, never raised to the sender.

Example counts are moderate (the file runs in a few seconds); the hypothesis
database is off so runs never write into the work tree.

Every device kind, not only the card: ``tools/fuzz.py``'s engine feeds
:data:`FRAMES_PER_KIND` seeded random frames to one device of each kind (its
own function codes, SDO requests on its objects, NMT, JR3 commands, SYNCs):
no device raises (no handler error), the tracemalloc peak above the
warmed-up state stays under :data:`PEAK_BOUND_BYTES`, and the device still
answers (SDO upload of 0x1000, the JR3 a get-state).
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from devices.canopen.objects import ObjectStore
from hil.protocols import cia402 as p
from hil.protocols.cia301 import NmtState
from hil.protocols.cia402 import State
from hil.cell import DEVICE_KINDS
from tests.helpers import CARD_IDS, abort_code, cached_od, card_with_cached_od, make_cell
from tools.fuzz import SDO_COMMANDS, fuzz_kind

FRAMES_PER_KIND = 21_000  # the first 1,000 warm up (tracemalloc starts after them)
PEAK_BOUND_BYTES = 256 << 10  # measured peaks: 3-50 KiB (tools/fuzz.py); a gross leak is more
#: the JR3 head's block plans are sized by block length (up to Jr3Sensor.MAX_PLANS of them,
#: at most RUN_BLOCK samples each: about 0.45 MB for a 512-sample catch-up), so a fuzz
#: whose frames step it by varied gaps fills them: bounded by construction (test below),
#: measured 271 KiB here
PEAK_BOUND_BYTES_BY_KIND = {"jr3_bridge": 4 << 20}

EMPHASIS_IDS = (0, 4, 5, 6, 127)
KEYS = sorted(ObjectStore(cached_od("stepper_card", 4)).entries)
CONTROLWORDS = (
    0x00,
    0x02,
    0x03,
    0x06,
    0x07,
    0x0B,
    0x0F,
    0x1F,
    0x2F,
    0x3F,
    0x5F,
    0x7F,
    0x80,
    0x10F,
    0x11F,
)
FUZZ_SETTINGS = dict(
    deadline=None,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

can_ids = st.one_of(
    st.builds(
        lambda code, node: (code << 7) | node, st.integers(0, 15), st.sampled_from(EMPHASIS_IDS)
    ),
    st.integers(0, 0x7FF),
)
raw_frames = st.tuples(st.just("frame"), can_ids, st.binary(max_size=8))
nmt_frames = st.tuples(
    st.just("frame"),
    st.just(0x000),
    st.builds(
        lambda command, node: bytes((command, node)),
        st.sampled_from((0x01, 0x01, 0x02, 0x80, 0x81, 0x82)),
        st.sampled_from(EMPHASIS_IDS),
    ),
)
sdo_frames = st.tuples(
    st.just("frame"),
    st.sampled_from(CARD_IDS).map(lambda n: 0x600 + n),
    st.builds(
        lambda cmd, key, data: struct.pack("<BHB", cmd, *key) + data,
        st.sampled_from(SDO_COMMANDS),
        st.sampled_from(KEYS),
        st.binary(min_size=4, max_size=4),
    ),
)
mode_writes = st.tuples(
    st.just("frame"),
    st.sampled_from(CARD_IDS).map(lambda n: 0x600 + n),
    st.builds(
        lambda axis, mode: (
            struct.pack("<BHBb", 0x2F, p.axis_index(p.MODES_OF_OPERATION, axis), 0, mode) + bytes(3)
        ),
        st.integers(0, 3),
        st.sampled_from((1, 3, 6, 8, 2, 0)),
    ),
)
controlword_rpdos = st.tuples(
    st.just("frame"),
    st.sampled_from(CARD_IDS).map(lambda n: 0x200 + n),
    st.lists(st.sampled_from(CONTROLWORDS), min_size=4, max_size=4).map(
        lambda words: struct.pack("<4H", *words)
    ),
)
target_rpdos = st.tuples(
    st.just("frame"),
    st.builds(
        lambda base, node: base + node, st.sampled_from((0x300, 0x400)), st.sampled_from(CARD_IDS)
    ),
    st.builds(
        lambda a, b: struct.pack("<2i", a, b),
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-(2**31), 2**31 - 1),
    ),
)
syncs = st.tuples(st.just("syncs"), st.integers(1, 60), st.sampled_from((b"", b"\x01")))
injections = st.tuples(
    st.just("inject"),
    st.sampled_from(CARD_IDS),
    st.sampled_from(("driver_alarm", "clear_driver_alarm")),
    st.integers(0, 3),
)
#: NMT start, then shutdown / switch on / enable operation on every axis by RPDO (one per SYNC)
#: and, in a random mode, a random target (pp: new set-point, pv: target velocity, csp: target)
bring_ups = st.tuples(
    st.just("bring_up"),
    st.sampled_from(CARD_IDS),
    st.sampled_from((1, 3, 6, 8)),
    st.integers(-2_000_000, 2_000_000),
)
events = st.lists(
    st.one_of(
        raw_frames,
        raw_frames,
        nmt_frames,
        sdo_frames,
        mode_writes,
        controlword_rpdos,
        controlword_rpdos,
        target_rpdos,
        target_rpdos,
        syncs,
        syncs,
        injections,
        bring_ups,
    ),
    min_size=1,
    max_size=50,
)


def fuzz_cell():
    return make_cell(CARD_IDS, factory=card_with_cached_od, host_nodes=False)


def check_invariants(cell) -> None:
    assert cell.side.dispatcher.handler_errors == []
    for node_id, card in cell.cards.items():
        assert card.nmt_state in set(NmtState), f"node {node_id}: {card.nmt_state!r}"
        for axis in card.axes:
            stored = card.store.get(p.axis_index(p.STATUSWORD, axis.n), 0)
            State.from_statusword(stored)
            State.from_statusword(axis.statusword())


def check_store(cell) -> None:
    for node_id, card in cell.cards.items():
        store = card.store
        for key, entry in store.entries.items():
            value = store.values[key]
            store.encode(key, value)  # raises if the value no longer fits its type
            if entry.min is not None:
                assert value >= entry.min, f"node {node_id} 0x{key[0]:04X}:{key[1]} = {value}"
            if entry.max is not None:
                assert value <= entry.max, f"node {node_id} 0x{key[0]:04X}:{key[1]} = {value}"


def play(cell, event) -> None:
    kind = event[0]
    if kind == "frame":
        _, can_id, data = event
        cell.send(can_id, data)
    elif kind == "syncs":
        _, count, data = event
        for _ in range(count):
            cell.send(0x080, data)
    elif kind == "bring_up":
        _, node_id, mode, target = event
        cell.nmt(0x01, node_id)
        for axis in range(4):
            cell.sdo_raw(
                struct.pack("<BHBb", 0x2F, p.axis_index(p.MODES_OF_OPERATION, axis), 0, mode)
                + bytes(3),
                node_id,
            )
            cell.sdo_raw(
                struct.pack(
                    "<BHBi",
                    0x23,
                    p.axis_index(p.TARGET_VELOCITY, axis),
                    0,
                    max(-24_000_000, min(24_000_000, target * 10)),
                ),
                node_id,
            )
        for word in (0x06, 0x07, 0x0F):
            cell.send(0x200 + node_id, struct.pack("<4H", *[word] * 4))
            cell.sync()
        cell.send(0x300 + node_id, struct.pack("<2i", target, -target))
        cell.send(0x400 + node_id, struct.pack("<2i", -target, target))
        cell.send(0x200 + node_id, struct.pack("<4H", *[0x1F] * 4))
        cell.sync()
    else:
        _, node_id, fault, axis = event
        cell.cards[node_id].inject(fault, axis=axis)


@settings(max_examples=250, **FUZZ_SETTINGS)
@given(events)
def test_random_frames_never_raise_and_every_node_stays_in_a_valid_state(trace):
    cell = fuzz_cell()
    try:
        for event in trace:
            play(cell, event)
            check_invariants(cell)
        cell.sync(5)
        check_invariants(cell)
        check_store(cell)
    finally:
        cell.close()


@settings(max_examples=150, **FUZZ_SETTINGS)
@given(
    st.lists(
        st.one_of(sdo_frames.map(lambda event: event[2]), st.binary(max_size=8)),
        min_size=1,
        max_size=30,
    )
)
def test_every_sdo_request_outside_a_block_download_is_answered_exactly_once(requests):
    cell = make_cell((4,), factory=card_with_cached_od, host_nodes=False)
    try:
        sdo = cell.card.sdo
        for data in requests:
            can_id = 0x604
            transfer = sdo.transfer
            in_block = transfer is not None and transfer.kind == "block" and not transfer.done
            start = cell.mark()
            cell.send(can_id, data)
            answers = cell.sent(0x584, since=start)
            client_abort = len(data) >= 1 and data[0] >> 5 == 4
            if in_block:
                assert len(answers) <= 1
            elif client_abort:
                assert answers == [], f"{data.hex()}: an abort is never answered"
            else:
                assert len(answers) == 1, f"{data.hex()}: {[a.data.hex() for a in answers]}"
                assert len(answers[0].data) == 8
        assert cell.side.dispatcher.handler_errors == []
    finally:
        cell.close()


@settings(max_examples=150, **FUZZ_SETTINGS)
@given(
    st.sampled_from(KEYS),
    st.sampled_from((0x23, 0x27, 0x2B, 0x2F, 0x22)),
    st.binary(min_size=4, max_size=4),
)
def test_aborted_sdo_download_changes_nothing(key, command, payload):
    cell = make_cell((4,), factory=card_with_cached_od, host_nodes=False)
    try:
        store = cell.card.store
        before = dict(store.values)
        response = cell.sdo_raw(struct.pack("<BHB", command, *key) + payload)
        assert response is not None and len(response) == 8
        if abort_code(response) is not None:
            assert response[1:4] == struct.pack("<HB", *key), "the abort names the object"
            assert store.values == before
        else:
            assert response[0] == 0x60
            changed = {k for k in store.values if store.values[k] != before[k]}
            if key[0] < 0x2000 and key[0] != 0x1003:  # no side effects in the store
                assert changed <= {key}, f"write of 0x{key[0]:04X}:{key[1]} changed {changed}"
        assert cell.side.dispatcher.handler_errors == []
        check_store(cell)
    finally:
        cell.close()


def test_a_failing_frame_tap_never_raises_out_of_the_dispatcher():
    cell = make_cell((4,), factory=card_with_cached_od, host_nodes=False)
    try:

        def broken_tap(t_us, direction, can_id, data):
            if can_id in (0x080, 0x584):
                raise OSError("recorder disk full")

        cell.side.dispatcher.taps.insert(0, broken_tap)
        cell.sync(100)  # the host's send must not raise; the devices still step
        assert cell.clock.now_us == 100_000
        beats = [f.t_us for f in cell.sent(0x704) if f.data == b"\x7f"]
        assert beats == [100_000], "the heartbeat is still produced"
        response = cell.sdo_raw(struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4))
        assert response is not None and response[0] == 0x43, "the device still answers"
        errors = cell.side.dispatcher.errors
        assert errors.count == 101, "each failure is counted"
        assert errors.by_source == {(None, "OSError"): 101}
        assert len(cell.side.dispatcher.handler_errors) == 1 + len(errors.recent) < 101
        assert "recorder disk full" in cell.side.dispatcher.handler_errors[0]
    finally:
        cell.close()


@pytest.mark.parametrize("kind", sorted(DEVICE_KINDS))
def test_every_device_kind_survives_random_frames_in_bounded_memory(kind):
    result = fuzz_kind(kind, FRAMES_PER_KIND, seed=12)
    assert result.frames >= 20_000
    assert result.errors == {}, f"{kind} raised: {result.errors}"
    bound = PEAK_BOUND_BYTES_BY_KIND.get(kind, PEAK_BOUND_BYTES)
    assert result.peak_bytes < bound, f"{kind}: peak {result.peak_bytes} bytes"
    assert result.sent > 0, f"{kind} never answered a frame"
    assert result.answers, f"{kind} no longer answers after the fuzz"


def test_the_jr3_head_keeps_a_bounded_number_of_block_plans():
    """Block lengths follow the timing (a late tick, a catch-up), which the bus decides: the
    head keeps at most MAX_PLANS plans, the oldest dropped first, and none for a block
    longer than RUN_BLOCK (the bridge runs a longer catch-up in such chunks)."""
    import numpy as np

    from devices.plants.jr3_sensor import Jr3Sensor

    sensor = Jr3Sensor()
    for n in range(1, 3 * Jr3Sensor.MAX_PLANS):
        sensor.head_block(np.zeros((n, 6)), 125e-6)
    assert len(sensor._plans) == Jr3Sensor.MAX_PLANS
    sensor.head_block(np.zeros((Jr3Sensor.RUN_BLOCK + 1, 6)), 125e-6)
    assert Jr3Sensor.RUN_BLOCK + 1 not in sensor._plans
