"""The safety PLC's scan watchdog (0x2460): a frozen scan must not keep a stale command alive.

Stepped cell of tests/test_safety_cell.py (PLC node 1 monitoring drive 2 and
card 4) at 1 ms and at cell_safety's 4 ms cycle. The scan is frozen with the
PLC's ``scan_freeze`` fault while its heartbeat and SRDO engine run on; the
tests pin down when the watchdog expires (not before 0x2460:1, at the first
step after it), what the PLC then sends (EMCY 0x6010, no SRDO), that the
drives reach their safe state within one SCT of it by SCT timeout, that an
e-stop pressed during the freeze never reaches them as a command, and what
clears it (NMT reset node only).
"""

from __future__ import annotations

import struct

import pytest
from canopen.sdo.exceptions import SdoAbortedError

from hil.protocols import cia301 as c
from hil.protocols import safe_motion as sm
from hil.protocols import safety_plc_od as od
from hil.protocols import srdo as s
from hil.protocols.cia402 import State
from hil.protocols.safe_motion import SafetyCommand, Stop, StopCause
from tests.helpers import make_cell
from tests.test_safety_cell import (
    CMD_INVERTED,
    CMD_NORMAL,
    SCT_US,
    _factory,
    emcys,
    plc_in_mode,
    run_plc,
    start_enable_csv,
)

WATCHDOG = c.EmcyCode.SOFTWARE_RESET_WATCHDOG
WATCHDOG_US = od.SCAN_WATCHDOG_MS * 1000


@pytest.fixture(params=[1000, 4000], ids=["1ms", "4ms"])
def cell(request):
    made = make_cell((1, 2, 4), factory=_factory(True), period_us=request.param)
    yield made
    made.close()


def commands_since(cell, t_us: int) -> list[SafetyCommand]:
    return [SafetyCommand.unpack(f.data) for f in cell.sent(CMD_NORMAL) if f.t_us > t_us]


def freeze_running_cell(cell, **params):
    """The PLC in M3 commanding the drives, drive 2 enabled; then its scan freezes."""
    plc = plc_in_mode(cell, 3)
    start_enable_csv(cell)
    run_plc(cell, 5, start=50)
    t_freeze = cell.clock.now_us
    plc.inject("scan_freeze", **params)
    return plc, t_freeze


def test_a_frozen_scan_expires_the_watchdog_and_the_drives_are_safe_within_one_sct(cell):
    plc, t_freeze = freeze_running_cell(cell)
    period = cell.clock.period_us
    run_plc(cell, 60_000 // period, start=100)
    trip = emcys(cell, 1, WATCHDOG)
    assert len(trip) == 1
    t_trip = trip[0].t_us
    # not before its time, and at the first step after it
    assert WATCHDOG_US < t_trip - t_freeze <= WATCHDOG_US + period
    since_ms, limit_ms = struct.unpack_from("<HH", trip[0].data, 3)
    assert limit_ms == od.SCAN_WATCHDOG_MS and since_ms * 1000 == t_trip - t_freeze
    assert trip[0].data[2] & c.ErrorRegisterBit.GENERIC
    assert plc.store.get(0x1001, 0) & c.ErrorRegisterBit.GENERIC
    assert cell.nodes[1].sdo[od.SCAN_WATCHDOG][2].raw == 1
    # nothing produced from the trip on; the heartbeat goes on (a running PLC to NMT)
    assert not [
        f for f in cell.sent() if f.can_id in (CMD_NORMAL, CMD_INVERTED) and f.t_us >= t_trip
    ]
    beats = [f for f in cell.sent(c.HEARTBEAT_BASE + 1) if f.t_us > t_trip]
    assert beats and beats[-1].data == bytes((c.NmtState.OPERATIONAL,))
    for node in (2, 4):
        timeout = emcys(cell, node, s.SrdoEmcy.SCT_EXPIRED)
        assert timeout, f"node {node}: no SCT expiry"
        assert timeout[0].t_us - t_trip <= SCT_US, (node, timeout[0].t_us, t_trip)
        assert cell.cards[node].safety.stop == Stop.ES
        assert cell.cards[node].safety.cause == StopCause.SRDO_SAFE_STATE


def test_an_estop_pressed_during_the_freeze_is_never_sent_and_the_drives_stop_by_timeout(cell):
    plc, t_freeze = freeze_running_cell(cell)
    before = plc.store.get(sm.SAFETY_COMMAND, 2)
    assert before == Stop.NONE
    plc.inputs.estop_pressed = True
    run_plc(cell, 60_000 // cell.clock.period_us, start=100)
    stale = commands_since(cell, t_freeze)
    assert len(stale) <= 1  # at most one refresh before the watchdog stopped the SRDO
    assert all(cmd.stop == Stop.NONE for cmd in stale)  # the scan never saw the e-stop
    assert not [f for f in cell.sent(s.GFC_ID)]
    t_trip = emcys(cell, 1, WATCHDOG)[0].t_us
    for node in (2, 4):
        assert emcys(cell, node, s.SrdoEmcy.SCT_EXPIRED)[0].t_us - t_trip <= SCT_US
        assert cell.cards[node].safety.cause == StopCause.SRDO_SAFE_STATE
    assert cell.cards[2].drive.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)


def test_an_expired_watchdog_outlasts_the_freeze_nmt_start_and_reset_communication(cell):
    plc, _ = freeze_running_cell(cell)
    run_plc(cell, 20_000 // cell.clock.period_us, start=100)
    assert plc.scan_watchdog_expired
    plc.inject("scan_resume")  # the scan would run again: the watchdog does not let it
    plc.inputs.estop_pressed = True
    cell.nmt(c.NmtCommand.ENTER_PRE_OPERATIONAL, 1)
    cell.nmt(c.NmtCommand.START, 1)
    cell.nmt(c.NmtCommand.RESET_COMMUNICATION, 1)
    cell.nmt(c.NmtCommand.START, 1)
    mark = cell.mark()
    run_plc(cell, 40_000 // cell.clock.period_us, start=200)
    assert plc.nmt_state == c.NmtState.OPERATIONAL
    assert not [f for f in cell.sent(since=mark) if f.can_id in (CMD_NORMAL, CMD_INVERTED)]
    assert not emcys(cell, 1, 0xFF30, mark)  # no scan: the e-stop input is not even read
    assert cell.nodes[1].sdo[od.SCAN_WATCHDOG][2].raw == 1
    assert len(emcys(cell, 1, WATCHDOG)) == 1  # one error, not one per NMT start


def test_nmt_reset_node_clears_the_watchdog_and_the_plc_commands_again(cell):
    plc, _ = freeze_running_cell(cell)
    run_plc(cell, 20_000 // cell.clock.period_us, start=100)
    assert plc.scan_watchdog_expired
    cell.nmt(c.NmtCommand.RESET_NODE, 1)
    assert not plc.scan_watchdog_expired and plc.store.get(0x1001, 0) == 0
    assert cell.nodes[1].sdo[od.SCAN_WATCHDOG][2].raw == 0
    cell.nmt(c.NmtCommand.START, 1)
    mark = cell.mark()
    run_plc(cell, 40_000 // cell.clock.period_us, start=300)
    assert len(cell.sent(CMD_NORMAL, mark)) >= 3  # the refresh every 10 ms again
    assert not emcys(cell, 1, WATCHDOG, mark)


def test_a_freeze_shorter_than_the_watchdog_time_is_tolerated(cell):
    period = cell.clock.period_us
    plc, t_freeze = freeze_running_cell(cell, duration_ms=od.SCAN_WATCHDOG_MS - 1)
    run_plc(cell, 60_000 // period, start=100)
    assert not emcys(cell, 1, WATCHDOG) and not plc.scan_watchdog_expired
    pairs = [f.t_us for f in cell.sent(CMD_NORMAL) if f.t_us > t_freeze]
    refresh_us = sm.REFRESH_MS * 1000  # on the refresh grid, as the steps meet it
    assert len(pairs) >= 5 and max(b - a for a, b in zip(pairs, pairs[1:])) < refresh_us + period
    for node in (2, 4):
        assert cell.cards[node].safety.stop == Stop.NONE


def test_the_watchdog_time_is_a_safety_parameter_with_its_range(cell):
    sdo = cell.nodes[1].sdo[od.SCAN_WATCHDOG]
    assert sdo[1].raw == od.SCAN_WATCHDOG_MS
    for value, code in ((0, 0x06090032), (od.SCAN_WATCHDOG_MAX_MS + 1, 0x06090031)):
        with pytest.raises(SdoAbortedError) as err:
            sdo[1].raw = value
        assert err.value.code == code
    with pytest.raises(SdoAbortedError) as err:
        sdo[2].raw = 1
    assert err.value.code == 0x06010002  # read only
    assert sdo[1].raw == od.SCAN_WATCHDOG_MS  # a refused write changes nothing
    sdo[1].raw = 12
    cell.nmt(c.NmtCommand.START)
    with pytest.raises(SdoAbortedError) as err:
        sdo[1].raw = 6
    assert err.value.code == 0x08000022  # only in pre-operational
    assert sdo[1].raw == 12
    assert od.SCAN_WATCHDOG_MAX_MS < sm.SCT_MS


def test_a_longer_watchdog_time_is_the_time_the_scan_may_stay_frozen(cell):
    cell.nodes[1].sdo[od.SCAN_WATCHDOG][1].raw = 20
    plc, t_freeze = freeze_running_cell(cell)
    period = cell.clock.period_us
    run_plc(cell, 60_000 // period, start=100)
    t_trip = emcys(cell, 1, WATCHDOG)[0].t_us
    assert 20_000 < t_trip - t_freeze <= 20_000 + period


@pytest.mark.parametrize(
    "params, accepted",
    [
        ({"duration_ms": 0}, "a whole number of ms >= 1"),
        ({"duration_ms": 2.5}, "a whole number of ms >= 1"),
        ({"for_ms": 3}, "scan_freeze takes only duration_ms, not for_ms"),
    ],
)
def test_a_bad_scan_freeze_is_refused_and_changes_nothing(cell, params, accepted):
    plc = plc_in_mode(cell, 3)
    with pytest.raises(ValueError, match=accepted):
        plc.inject("scan_freeze", **params)
    run_plc(cell, 30_000 // cell.clock.period_us, start=100)
    assert not plc.scan_watchdog_expired


def test_hil_dump_names_the_watchdog_emcy():
    from hil.protocols.canopen_decode import CanopenDecoder

    frame = bytes((0x10, 0x60, 0x01, 6, 0, od.SCAN_WATCHDOG_MS, 0, 0))
    assert "0x6010 SOFTWARE_RESET_WATCHDOG, error register 0x01" in CanopenDecoder(
        {1: "safety_plc"}
    ).describe(c.EMCY_BASE + 1, frame)


def test_a_scan_that_raises_while_0x1029_keeps_the_plc_operational_trips_the_watchdog(cell):
    plc = plc_in_mode(cell, 3)
    cell.nodes[1].sdo[0x1029][2].raw = 1  # internal error: no NMT change

    def broken(inputs):
        raise RuntimeError("scan bug")

    plc.monitor.step = broken
    t_bug = cell.clock.now_us
    run_plc(cell, 60_000 // cell.clock.period_us, start=100)
    assert plc.nmt_state == c.NmtState.OPERATIONAL
    assert emcys(cell, 1, c.EmcyCode.SOFTWARE_INTERNAL)  # the fault isolation's EMCY
    t_trip = emcys(cell, 1, WATCHDOG)[0].t_us  # and the watchdog's: no scan completes
    assert t_trip - t_bug <= WATCHDOG_US + cell.clock.period_us
    assert not [f for f in cell.sent(CMD_NORMAL) if f.t_us >= t_trip]
    for node in (2, 4):
        assert emcys(cell, node, s.SrdoEmcy.SCT_EXPIRED)[0].t_us - t_trip <= SCT_US


def test_the_scan_faults_are_live_faults_a_real_plc_accepts():
    from hil.telemetry import LIVE_FAULTS, ControlError, check_fault
    from hil.telemetry.session import device_injector

    made = make_cell((1,), factory=_factory(True), host_nodes=False)
    try:
        plc = made.cards[1]
        inject = device_injector(made.side.devices, made.side.dispatcher.run_locked)
        assert set(LIVE_FAULTS["safety_plc"]) >= {"scan_freeze", "scan_resume"}
        made.nmt(c.NmtCommand.START)
        made.sync(5)
        inject(1, "scan_freeze", check_fault("safety_plc", 1, "scan_freeze", {}))
        inject(1, "scan_resume", check_fault("safety_plc", 1, "scan_resume", {}))
        made.sync(20)
        assert not plc.scan_watchdog_expired  # resumed before any step was missed
        inject(
            1,
            "scan_freeze",
            check_fault("safety_plc", 1, "scan_freeze", {"duration_ms": od.SCAN_WATCHDOG_MS + 2}),
        )
        made.sync(20)
        assert plc.scan_watchdog_expired
        with pytest.raises(ControlError, match="an integer >= 1"):
            check_fault("safety_plc", 1, "scan_freeze", {"duration_ms": 0})
    finally:
        made.close()
