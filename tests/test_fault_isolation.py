"""One faulty device never stops the others (issue 12, item 2), and faults cost bounded memory.

The cell is the default cell (every device kind at its default node ID). A
device whose own code raises enters its error state: a CANopen device sends
EMCY 0x6100 once, sets 0x1001 bit 0, changes its NMT state as 0x1029:2 says
and keeps answering NMT and SDO; the JR3 bridge (no error state in its
dialect) is reset by its watchdog and boots again. Every other device, the
world step and the observers run every cycle meanwhile. Counts of frames
only, no timing.
"""

from __future__ import annotations

import math
import struct

import pytest

from devices.jr3.bridge import RESET_ACK_QUEUE
from hil.cell import DEVICE_KINDS, default_cell
from hil.dispatch import MAX_PENDING, RECENT_ERRORS
from hil.protocols import jr3_can as jr3
from hil.protocols.cia301 import NmtState, SdoAbort
from tests.helpers import abort_code, expedited_download, make_cell, upload_request

SPECS = {d.node_id: d for d in default_cell().devices}
CANOPEN_NODES = {
    kind: node for node, d in SPECS.items() for kind in [d.kind] if kind != "jr3_bridge"
}
JR3 = 0x20
PD3 = 16
FORCES = jr3.cob_id(jr3.Op.FORCES, JR3)
INIT_SYNCS = 110  # the JR3's 100 ms initialisation, and some


def default_device(node_id, clock):
    spec = SPECS[node_id]
    return DEVICE_KINDS[spec.kind](node_id, clock, **spec.params)


@pytest.fixture
def cell():
    """The default cell, every CANopen node operational, the JR3 streaming by SYNC."""
    made = make_cell(sorted(SPECS), factory=default_device, host_nodes=False)
    made.world_calls = []
    made.observer_calls = []
    made.side.world_step = made.world_calls.append
    made.side.observers.append(made.observer_calls.append)
    made.sync(INIT_SYNCS)
    made.nmt(0x01, 0)
    made.send(jr3.cob_id(jr3.Op.START_SYNC, JR3), jr3.encode_start_sync(0.0))
    made.sync(5)
    yield made
    made.close()


def download(cell, node, index, sub, payload):
    response = cell.sdo_raw(expedited_download(index, sub, payload), node)
    assert response is not None and response[0] == 0x60, (
        f"0x{index:04X}:{sub}: {None if response is None else response.hex()}"
    )


def upload(cell, node, index, sub=0):
    return cell.sdo_raw(upload_request(index, sub), node)


def emcys(cell, node, since):
    return [f.data for f in cell.sent(0x80 + node, since)]


def per_sync_frames_of_others(cell, node, since):
    """(TPDO1 frames per node other than ``node``, JR3 force frames) since a mark."""
    tpdos = {n: len(cell.sent(0x180 + n, since)) for n in CANOPEN_NODES.values() if n != node}
    return tpdos, len(cell.sent(FORCES, since))


def break_application(device):
    """A firmware bug in the device's per-cycle work: every call raises from now on."""
    if device.kind == "jr3_bridge":

        def source(t_s):
            raise ZeroDivisionError("bug in the head's sample path")

        device.wrench_source = source
        return

    def step(now_us):
        raise RuntimeError(f"bug in the {device.kind} firmware")

    device.step = step


# --- the reproduction of the issue ---------------------------------------------------------------
def remap_tpdo1_to_pv1(cell):
    """0x6121:1 = 3e38, 0x6124:1 = -3e38 (finite REAL32), TPDO1 = 0x6130:1 alone."""
    download(cell, PD3, 0x6121, 1, struct.pack("<f", 3e38))
    download(cell, PD3, 0x6124, 1, struct.pack("<f", -3e38))
    cell.nmt(0x80, PD3)
    download(cell, PD3, 0x1800, 1, struct.pack("<I", 0xC0000000 | 0x190))
    download(cell, PD3, 0x1A00, 0, b"\x00")
    download(cell, PD3, 0x1A00, 1, struct.pack("<I", 0x61300120))
    download(cell, PD3, 0x1A00, 0, b"\x01")
    download(cell, PD3, 0x1800, 1, struct.pack("<I", 0x40000190))


def test_pd3_pv_beyond_real32_is_inf_as_float32_firmware_computes_it(cell):
    """The issue's reproduction: the PV 6e38 overflows REAL32 to +inf (it raised before)."""
    remap_tpdo1_to_pv1(cell)
    start = cell.mark()
    cell.nmt(0x01, PD3)
    cell.sync(50)
    assert len(cell.sent(FORCES, start)) == 50
    pvs = [struct.unpack("<f", f.data)[0] for f in cell.sent(0x190, start)]
    assert pvs == [math.inf] * 50
    assert upload(cell, PD3, 0x6130, 1)[4:8] == struct.pack("<f", math.inf)
    assert upload(cell, PD3, 0x7130, 1)[4:6] == struct.pack("<h", 32767), "INT16 PV saturates"
    assert cell.side.dispatcher.errors.count == 0


def test_a_pd3_whose_tpdo_cannot_be_packed_costs_only_the_pd3(cell):
    """The issue's failure itself: packing TPDO1 raises on every SYNC (a stored PV that
    REAL32 cannot carry), as it did before the PV saturated."""
    remap_tpdo1_to_pv1(cell)
    pd3 = cell.cards[PD3]
    sample = pd3._sample

    def sample_storing_a_pv_real32_cannot_carry(t_us, publish_emcy=True):
        sample(t_us, publish_emcy)
        pd3.store.values[(0x6130, 1)] = 6e38

    pd3._sample = sample_storing_a_pv_real32_cannot_carry
    before = cell.mark()
    cell.sync(5)
    assert len(cell.sent(FORCES, before)) == 5
    start = cell.mark()
    cell.nmt(0x01, PD3)
    cell.sync(50)

    assert len(cell.sent(FORCES, start)) == 50, "the JR3 after the PD3 still streams"
    tpdos, _ = per_sync_frames_of_others(cell, PD3, start)
    assert set(tpdos.values()) == {50}, tpdos
    assert cell.world_calls[-50:] == [cell.clock.now_us - 1000 * k for k in range(49, -1, -1)]
    assert len(cell.observer_calls) == len(cell.world_calls)
    emcy = emcys(cell, PD3, start)
    assert len(emcy) == 1 and emcy[0][:3] == bytes((0x00, 0x61, 0x01)), [e.hex() for e in emcy]
    assert cell.sent(0x190, start) == [], "the failing TPDO is never half sent"
    assert pd3.nmt_state == NmtState.PRE_OPERATIONAL, "0x1029:2 = 0: pre-operational"
    assert abort_code(upload(cell, PD3, 0x6130, 1)) == SdoAbort.GENERAL_ERROR
    assert upload(cell, PD3, 0x1001)[4] & 0x01
    assert upload(cell, PD3, 0x1003, 1)[4:6] == b"\x00\x61"
    errors = cell.side.dispatcher.errors
    assert errors.by_source == {(PD3, "OverflowError"): 2}, "one TPDO, one SDO upload"


def test_reset_node_clears_the_internal_error(cell):
    pd3 = cell.cards[PD3]
    original = pd3.step
    break_application(pd3)
    cell.sync(3)
    assert pd3.internal_error and pd3.nmt_state == NmtState.PRE_OPERATIONAL
    del pd3.step  # the bug is gone (the instance attribute shadowed the method)
    assert pd3.step == original
    start = cell.mark()
    cell.nmt(0x81, PD3)
    assert [f.data for f in cell.sent(0x700 + PD3, start)] == [b"\x00"]
    assert not pd3.internal_error and upload(cell, PD3, 0x1001)[4] == 0
    cell.nmt(0x01, PD3)
    cell.sync(10)
    assert len(cell.sent(0x190, start)) == 10 and emcys(cell, PD3, start) == []


# --- every device kind ---------------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(CANOPEN_NODES))
def test_a_canopen_device_whose_firmware_raises_enters_its_error_state_and_the_cycle_goes_on(
    cell, kind
):
    node = CANOPEN_NODES[kind]
    device = cell.cards[node]
    break_application(device)
    start = cell.mark()
    cell.sync(200)

    tpdos, forces = per_sync_frames_of_others(cell, node, start)
    assert set(tpdos.values()) == {200} and forces == 200, (tpdos, forces)
    assert len(cell.world_calls) == len(cell.observer_calls) == INIT_SYNCS + 5 + 200
    emcy = emcys(cell, node, start)
    internal = [e for e in emcy if e[:2] == b"\x00\x61"]
    assert len(internal) == 1 and internal[0][2] & 0x01, [e.hex() for e in emcy]
    assert device.nmt_state == NmtState.PRE_OPERATIONAL
    beats = [f.data for f in cell.sent(0x700 + node, start)]
    assert beats and beats[-1] == bytes((NmtState.PRE_OPERATIONAL,)), "heartbeat goes on"
    assert upload(cell, node, 0x1000)[0] == 0x43, "SDO still answers"
    errors = cell.side.dispatcher.errors
    assert errors.by_source == {(node, "RuntimeError"): 200}, "each failing step is counted"


@pytest.mark.parametrize("behaviour, state", [(1, NmtState.OPERATIONAL), (2, NmtState.STOPPED)])
def test_error_behaviour_0x1029_2_chooses_the_nmt_state(cell, behaviour, state):
    node = CANOPEN_NODES["stepper_card"]
    download(cell, node, 0x1029, 2, bytes((behaviour,)))
    break_application(cell.cards[node])
    start = cell.mark()
    cell.sync(100)
    assert cell.cards[node].nmt_state == state
    assert [e[:2] for e in emcys(cell, node, start)] == [b"\x00\x61"]
    assert [f.data for f in cell.sent(0x700 + node, start)] == [bytes((state,))]
    others, forces = per_sync_frames_of_others(cell, node, start)
    assert set(others.values()) == {100} and forces == 100


def test_error_behaviour_refuses_values_it_does_not_know(cell):
    node = CANOPEN_NODES["bldc_drive"]
    response = cell.sdo_raw(expedited_download(0x1029, 2, b"\x03"), node)
    assert abort_code(response) == SdoAbort.VALUE_TOO_HIGH
    assert upload(cell, node, 0x1029, 2)[4] == 0


def test_the_jr3_bridge_whose_firmware_raises_reboots_and_the_others_go_on(cell):
    bridge = cell.cards[JR3]
    break_application(bridge)
    start = cell.mark()
    cell.sync(1)
    assert bridge.reboots == 1 and bridge.state == jr3.State.NOT_INITIALISED
    assert bridge.mode is None and bridge.frame_counter == 0
    bridge.wrench_source = None  # the bug is gone: the initialisation completes
    cell.sync(150)
    assert [f.data for f in cell.sent(jr3.cob_id(jr3.Op.BOOTUP, JR3), start)] == [b""]
    assert cell.sent(FORCES, start) == [], "no stream until the host starts it again"
    tpdos, _ = per_sync_frames_of_others(cell, JR3, start)
    assert set(tpdos.values()) == {151}
    cell.send(jr3.cob_id(jr3.Op.START_SYNC, JR3), jr3.encode_start_sync(0.0))
    cell.sync(3)
    counters = [jr3.decode_data(f.data)[1] for f in cell.sent(FORCES, start)]
    assert counters == [0, 1, 2], "the frame counter restarted with the reboot"


def test_a_failing_world_step_or_observer_is_counted_and_the_devices_go_on(cell):
    def world(now_us):
        raise ValueError("bug in the world")

    def observer(now_us):
        raise KeyError("bug in telemetry")

    cell.side.world_step = world
    cell.side.observers.insert(0, observer)
    start = cell.mark()
    cell.sync(20)
    tpdos, forces = per_sync_frames_of_others(cell, None, start)
    assert set(tpdos.values()) == {20} and forces == 20
    assert len(cell.observer_calls) == INIT_SYNCS + 5 + 20, "the next observer still runs"
    assert cell.side.dispatcher.errors.by_source == {
        (None, "ValueError"): 20,
        (None, "KeyError"): 20,
    }
    assert all(d.nmt_state == NmtState.OPERATIONAL for n, d in cell.cards.items() if n != JR3)


# --- bounded memory ---------------------------------------------------------------------------
def test_handler_errors_are_counted_per_node_and_kind_in_a_fixed_ring(cell):
    node = CANOPEN_NODES["pd3_daq"]
    break_application(cell.cards[node])
    cell.sync(300)
    errors = cell.side.dispatcher.errors
    assert errors.count == 300 and errors.by_source == {(node, "RuntimeError"): 300}
    assert len(errors.entries()) == 1 + RECENT_ERRORS
    texts = cell.side.dispatcher.handler_errors
    assert len(texts) == 1 + RECENT_ERRORS and "bug in the pd3_daq firmware" in texts[0]
    assert f"node {node}" in texts[-1] and "firmware step" in texts[-1]


def test_short_force_frames_leave_the_plc_unharmed(cell):
    """The PLC's force input takes a dialect force frame (8 bytes); others are ignored."""
    plc = cell.cards[1]
    before = plc._force_us
    for _ in range(2000):
        cell.send(FORCES, bytes(6))
    assert cell.side.dispatcher.errors.count == 0 and plc._force_us == before


def test_a_reset_flood_queues_at_most_the_bridges_reply_queue(cell):
    bridge = cell.cards[JR3]
    ack = jr3.cob_id(jr3.Op.ACK, JR3)
    start = cell.mark()
    for _ in range(20_000):
        cell.send(jr3.cob_id(jr3.Op.RESET, JR3))
    assert cell.sent(ack, start) == []
    cell.sync(150)
    acks = cell.sent(ack, start)
    assert [f.data for f in acks] == [b"\x00"] * RESET_ACK_QUEUE
    assert bridge.replies_dropped == 20_000 - RESET_ACK_QUEUE


def test_handlers_that_answer_each_other_without_end_are_cut_at_the_cascade_bound(cell):
    dispatcher = cell.side.dispatcher
    dispatcher.subscribe(0x7F0, lambda can_id, data: dispatcher.send(0x7F0, data))
    start = cell.mark()
    cell.send(0x7F0, b"\x01")
    assert len(cell.sent(0x7F0, start)) == MAX_PENDING
    assert dispatcher.frames_overrun == 1
    cell.sync(1)  # the next frame is a new cascade: the devices still step
    tpdos, forces = per_sync_frames_of_others(cell, None, start)
    assert set(tpdos.values()) == {1} and forces == 1
