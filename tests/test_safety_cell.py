"""CANopen Safety end to end: the SRDO engine, the drives' reactions and the PLC, on the bus.

Stepped 1 ms cell: safety PLC (node 1, monitoring 2 and 4), BLDC drive (node 2)
and stepper card (node 4), both commissioned into the PLC's configuration. The
fault tests inject each fault the issue lists and measure, in device time,
that the consumers reach their safe state within one SCT (25 ms) of the
fault: of the faulty frame, of the first pair that did not come, of the GFC,
of the e-stop press or the curtain interruption.
"""

from __future__ import annotations

import struct

import pytest
from canopen.sdo.exceptions import SdoAbortedError

from devices.bldc.drive import BldcDrive
from devices.safety_plc.plc import SafetyPlc
from devices.stepper.card import StepperCard
from hil.protocols import cia301 as c
from hil.protocols import jr3_can
from hil.protocols import safe_motion as sm
from hil.protocols import srdo as s
from hil.protocols.cia402 import State
from hil.protocols.safe_motion import SafetyCommand, Stop, StopCause
from safety.modes import EventCode
from tests.helpers import make_cell

SCT_US = sm.SCT_MS * 1000
CMD_NORMAL, CMD_INVERTED = s.default_cob_ids(1, 1)


def _factory(with_plc: bool):
    def build(node, clock):
        if node == 1:
            return SafetyPlc(1, clock, monitored_nodes=[2, 4])
        if node == 2:
            return BldcDrive(2, clock, safety_plc_node=1)
        return StepperCard(4, clock, safety_plc_node=1)

    return build


@pytest.fixture
def drives():
    """Drive 2 and card 4 commissioned for a PLC at node 1, but no PLC: the test plays it."""
    made = make_cell((2, 4), factory=_factory(False))
    yield made
    made.close()


@pytest.fixture
def cell():
    made = make_cell((1, 2, 4), factory=_factory(True))
    yield made
    made.close()


def send_command(cell, command: SafetyCommand, inverted: bytes | None = None) -> None:
    normal, inv = s.encode_pair(command.pack())
    cell.send(CMD_NORMAL, normal)
    cell.send(CMD_INVERTED, inv if inverted is None else inverted)


RUN = SafetyCommand(3, Stop.NONE, 650, 150)


def start_and_enable(cell, *, command=RUN) -> BldcDrive:
    """Operational, a valid command, drive 2 enabled in csv."""
    cell.nmt(c.NmtCommand.START)
    if 1 not in cell.cards:
        send_command(cell, command)
    return start_enable_csv(cell)


def start_enable_csv(cell) -> BldcDrive:
    """Drive 2 in csv, walked to operation enabled by SDO."""
    drive = cell.cards[2]
    sdo = cell.nodes[2].sdo
    sdo[0x6060].raw = 9
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    assert drive.drive.state is State.OPERATION_ENABLED
    return drive


def emcys(cell, node: int, code: int, since: int = 0):
    return [
        f
        for f in cell.sent(c.EMCY_BASE + node, since)
        if struct.unpack_from("<H", f.data)[0] == code
    ]


def keep_alive(cell, n_ms: int, command=RUN, every_ms: int = 10) -> None:
    """The test's PLC: a valid pair every ``every_ms`` for ``n_ms`` cycles."""
    for k in range(n_ms):
        if k % every_ms == 0:
            send_command(cell, command)
        cell.sync()


def safe_within_sct(cell, code: int, t_fault_us: int, nodes=(2, 4)) -> None:
    for node in nodes:
        found = emcys(cell, node, code)
        assert found, f"node {node}: no EMCY 0x{code:04X}"
        assert found[0].t_us - t_fault_us <= SCT_US, (node, found[0].t_us, t_fault_us)
        device = cell.cards[node]
        assert device.safety.stop == Stop.ES
        assert device.safety.cause == StopCause.SRDO_SAFE_STATE


# --- the consumer faults, the test playing the PLC ------------------------------------------
def test_valid_pairs_keep_the_drive_running_and_deliver_the_command(drives):
    drive = start_and_enable(drives)
    keep_alive(drives, 100)
    assert drive.safety.stop == Stop.NONE and drive.safety.limit_mm_s == 650
    assert drive.store.get(sm.SAFETY_COMMAND, 3) == 650
    assert drive.store.get(sm.SAFETY_COMMAND_INVERTED, 3) == 650 ^ 0xFFFF
    assert drive.drive.state is State.OPERATION_ENABLED
    speed_frames = drives.sent(s.default_cob_ids(1, 2)[0])
    assert len(speed_frames) >= 10  # the drive's own safe-speed SRDO every 10 ms


def test_inverted_copy_wrong_by_one_bit_is_the_safe_state_at_once(drives):
    drive = start_and_enable(drives)
    keep_alive(drives, 30)
    normal, inverted = s.encode_pair(RUN.pack())
    broken = bytes((inverted[0] ^ 0x10,)) + inverted[1:]
    t_fault = drives.clock.now_us
    send_command(drives, RUN, inverted=broken)
    safe_within_sct(drives, s.SrdoEmcy.INVERSE_MISMATCH, t_fault)
    assert drive.drive.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)
    keep_alive(drives, 50)  # latched: later valid pairs change nothing
    assert drive.safety.stop == Stop.ES


def test_second_frame_later_than_srvt(drives):
    start_and_enable(drives)
    keep_alive(drives, 30)
    normal, inverted = s.encode_pair(RUN.pack())
    t_fault = drives.clock.now_us
    drives.send(CMD_NORMAL, normal)
    drives.sync(sm.SRVT_MS + 2)
    drives.send(CMD_INVERTED, inverted)
    safe_within_sct(drives, s.SrdoEmcy.SRVT_EXCEEDED, t_fault)
    found = emcys(drives, 2, s.SrdoEmcy.SRVT_EXCEEDED)[0]
    assert found.t_us - t_fault <= sm.SRVT_MS * 1000 + 1000  # SRVT plus one step


def test_no_srdo_for_longer_than_sct(drives):
    start_and_enable(drives)
    keep_alive(drives, 30)
    last_pair = max(f.t_us for f in drives.frames if f.can_id == CMD_INVERTED)
    first_missing = last_pair + 10_000
    drives.sync(40)
    safe_within_sct(drives, s.SrdoEmcy.SCT_EXPIRED, first_missing)


def test_short_frame(drives):
    start_and_enable(drives)
    keep_alive(drives, 30)
    t_fault = drives.clock.now_us
    normal, _ = s.encode_pair(RUN.pack())
    drives.send(CMD_NORMAL, normal[:5])
    safe_within_sct(drives, s.SrdoEmcy.WRONG_LENGTH, t_fault)
    assert emcys(drives, 2, s.SrdoEmcy.WRONG_LENGTH)[0].t_us == t_fault


def test_gfc_sends_every_consumer_to_its_safe_state_and_0x001_with_data_is_no_gfc(drives):
    start_and_enable(drives)
    keep_alive(drives, 30)
    drives.send(s.GFC_ID, b"\x00")  # not a GFC: ignored
    keep_alive(drives, 5)
    assert drives.cards[2].safety.stop == Stop.NONE
    t_fault = drives.clock.now_us
    drives.send(s.GFC_ID, b"")
    safe_within_sct(drives, s.SrdoEmcy.GFC, t_fault)
    assert emcys(drives, 4, s.SrdoEmcy.GFC)[0].t_us == t_fault


def test_safe_state_lasts_until_the_node_reenters_operational(drives):
    drive = start_and_enable(drives)
    keep_alive(drives, 20)
    drives.send(s.GFC_ID, b"")
    assert drive.safety.stop == Stop.ES
    drives.nmt(c.NmtCommand.ENTER_PRE_OPERATIONAL, 2)
    drives.nmt(c.NmtCommand.START, 2)
    assert drive.srdo.consumer_state(sm.COMMAND_SRDO) == 1  # waiting for the first pair
    mark = drives.mark()
    keep_alive(drives, 20)
    assert drive.safety.stop == Stop.NONE
    assert emcys(drives, 2, 0x0000, mark)  # the safe-state error is gone: error reset


def test_enabling_is_refused_while_no_valid_command_has_arrived(drives):
    drives.nmt(c.NmtCommand.START)
    sdo = drives.nodes[2].sdo
    sdo[0x6060].raw = 9
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    drive = drives.cards[2]
    assert drive.drive.state is State.SWITCHED_ON  # inhibited: no permission yet
    assert sdo[0x6041].raw & (1 << 15)  # statusword bit 15: safety stop active
    assert drive.safety.cause == StopCause.NO_COMMAND_YET
    send_command(drives, RUN)
    sdo[0x6040].raw = 0x0F
    assert drive.drive.state is State.OPERATION_ENABLED


# --- reactions to the command -----------------------------------------------------------------
def test_speed_limit_clamps_csv_with_emcy_and_the_safe_speed_reports_it(drives):
    drive = start_and_enable(drives, command=SafetyCommand(1, Stop.NONE, 140, 10))
    keep_alive(drives, 10, SafetyCommand(1, Stop.NONE, 140, 10))
    mark = drives.mark()
    drives.nodes[2].sdo[0x60FF].raw = 600_000  # 300 mm/s asked, 140 allowed
    keep_alive(drives, 400, SafetyCommand(1, Stop.NONE, 140, 10))
    assert emcys(drives, 2, sm.SPEED_LIMIT_EXCEEDED_EMCY, mark)
    assert abs(drive.motor.velocity_m_s) * 1e3 <= 140.0
    assert abs(drive.motor.velocity_m_s) * 1e3 > 120.0
    speed = sm.SafeSpeed.unpack(drives.sent(s.default_cob_ids(1, 2)[0])[-1].data)
    assert speed.limit_mm_s == 140 and 120 < speed.speed_mm_s <= 140
    assert speed.state & sm.StateBit.CLAMPING
    assert drive.store.get(0x6041, 0) & (1 << 11)  # internal limit active
    mark = drives.mark()
    drives.nodes[2].sdo[0x60FF].raw = 100_000  # 50 mm/s: within the limit again
    keep_alive(drives, 20, SafetyCommand(1, Stop.NONE, 140, 10))
    assert emcys(drives, 2, 0x0000, mark)  # the clamp error is gone


def test_os_halts_and_holds_then_release_resumes(drives):
    drive = start_and_enable(drives)
    drives.nodes[2].sdo[0x60FF].raw = 400_000  # 200 mm/s
    keep_alive(drives, 200)
    assert drive.motor.velocity_m_s > 0.19
    keep_alive(drives, 400, SafetyCommand(3, Stop.OS, 0, 150))
    assert abs(drive.motor.velocity_m_s) < 0.002
    assert drive.drive.state is State.OPERATION_ENABLED and drive.power_on  # power kept
    held = drive.motor.position_m
    keep_alive(drives, 200, SafetyCommand(3, Stop.OS, 0, 150))
    assert abs(drive.motor.position_m - held) < 1e-3
    keep_alive(drives, 300)
    assert drive.motor.velocity_m_s > 0.19  # released: the host's velocity again


def test_es_is_a_quick_stop_and_enabling_stays_refused(drives):
    drive = start_and_enable(drives)
    drives.nodes[2].sdo[0x60FF].raw = 400_000
    keep_alive(drives, 200)
    mark = drives.mark()
    keep_alive(drives, 200, SafetyCommand(3, Stop.ES, 0, 150))
    assert emcys(drives, 2, sm.SAFETY_STOP_EMCY, mark)[0].data[3:5] == bytes(
        (Stop.ES, StopCause.COMMAND)
    )
    assert drive.drive.state is State.SWITCH_ON_DISABLED and not drive.power_on
    sdo = drives.nodes[2].sdo
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    assert drive.drive.state is not State.OPERATION_ENABLED


def test_stepper_move_slows_on_the_fly_to_the_limit_and_halts_on_os(drives):
    drives.nmt(c.NmtCommand.START)
    send_command(drives, RUN)
    card = drives.cards[4]
    sdo = drives.nodes[4].sdo
    sdo[0x2000][1].raw = 1000  # steps per revolution: 40 mm of travel per 1000 steps
    sdo[0x6060].raw = 1
    sdo[0x6081].raw = 160_000  # 16000 step/s = 640 mm/s, within M3's 650
    sdo[0x6083].raw = 100_000
    sdo[0x6084].raw = 100_000
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    sdo[0x607A].raw = 200_000
    sdo[0x6040].raw = 0x1F
    keep_alive(drives, 300)
    axis = card.axes[0]
    assert axis.profile.velocity == pytest.approx(16000)
    limit = SafetyCommand(1, Stop.NONE, 200, 10)  # 200 mm/s = 5000 step/s
    mark = drives.mark()
    keep_alive(drives, 300, limit)
    assert axis.profile.velocity == pytest.approx(5000)
    assert emcys(drives, 4, sm.SPEED_LIMIT_EXCEEDED_EMCY, mark)
    keep_alive(drives, 300, SafetyCommand(1, Stop.OS, 0, 10))
    assert axis.profile.velocity == 0 and axis.drive.state is State.OPERATION_ENABLED
    position = axis.profile.position
    keep_alive(drives, 100, SafetyCommand(1, Stop.OS, 0, 10))
    assert axis.profile.position == position
    keep_alive(drives, 300, limit)  # released: the move resumes, at the limit
    assert axis.profile.velocity == pytest.approx(5000)
    assert axis.profile.position > position + 1000
    assert axis.move_target == 200_000


# --- configuration and signatures --------------------------------------------------------------
def test_srdo_configuration_rules(drives):
    sdo = drives.nodes[2].sdo
    comm = s.comm_param_index(2)
    for index, sub, value, code in (
        (comm, 4, 1, 0x06090030),  # transmission type only 254
        (comm, 5, 0x102, 0x06090030),  # normal COB-ID must be odd
        (comm, 6, 0x181, 0x06090030),  # inverted even, within 0x101..0x180
        (s.CONFIG_VALID_INDEX, 0, 0x12, 0x06090030),
        (s.mapping_index(2), 0, 3, 0x06040042),  # odd count
        (s.mapping_index(2), 1, 0x60410010, 0x08000022),
    ):  # count not 0
        with pytest.raises(SdoAbortedError) as err:
            (sdo[index] if index == s.CONFIG_VALID_INDEX else sdo[index][sub]).raw = value
        assert err.value.code == code, (hex(index), sub)
    drives.nmt(c.NmtCommand.START)
    with pytest.raises(SdoAbortedError) as err:
        sdo[comm][2].raw = 30
    assert err.value.code == 0x08000022  # only in pre-operational


def test_signature_mismatch_keeps_the_node_from_operational_and_consumers_go_safe(cell):
    plc = cell.cards[1]
    sdo = cell.nodes[1].sdo
    good = sdo[s.SIGNATURE_INDEX][1].raw
    sdo[s.SIGNATURE_INDEX][1].raw = good ^ 0x0001
    mark = cell.mark()
    cell.nmt(c.NmtCommand.START)
    t_start = cell.clock.now_us
    assert plc.nmt_state == c.NmtState.PRE_OPERATIONAL
    refusal = emcys(cell, 1, s.SrdoEmcy.CONFIGURATION_INVALID, mark)
    assert refusal and refusal[0].data[3] == 1  # SRDO 1's signature
    cell.sync(40)
    safe_within_sct(cell, s.SrdoEmcy.SCT_EXPIRED, t_start)
    # the right signature and 0x13FE again: the node starts
    sdo[s.SIGNATURE_INDEX][1].raw = good
    cell.nmt(c.NmtCommand.START, 1)
    assert plc.nmt_state == c.NmtState.OPERATIONAL


def test_a_parameter_write_clears_the_valid_flag_until_the_signature_is_renewed(cell):
    plc = cell.cards[1]
    sdo = cell.nodes[1].sdo
    comm = s.comm_param_index(1)
    sdo[comm][2].raw = 20  # refresh 20 ms
    assert sdo[s.CONFIG_VALID_INDEX].raw == 0
    cell.nmt(c.NmtCommand.START, 1)
    assert plc.nmt_state == c.NmtState.PRE_OPERATIONAL
    assert emcys(cell, 1, s.SrdoEmcy.CONFIGURATION_INVALID)[-1].data[3] == 0  # 0x13FE
    sdo[s.SIGNATURE_INDEX][1].raw = plc.srdo.signature(1)
    sdo[s.CONFIG_VALID_INDEX].raw = s.CONFIG_VALID
    cell.nmt(c.NmtCommand.START, 1)
    assert plc.nmt_state == c.NmtState.OPERATIONAL


# --- the PLC ------------------------------------------------------------------------------------
def force_frame(counter: int) -> bytes:
    return jr3_can.encode_data((0, 0, 0), counter)


def run_plc(cell, n_ms: int, start: int = 0) -> None:
    """Cycles with the JR3's force stream (zero force, every 10 ms) the PLC needs."""
    for k in range(n_ms):
        if (start + k) % 10 == 0:
            cell.send(jr3_can.cob_id(jr3_can.Op.FORCES, 0x20), force_frame(start + k))
        cell.sync()


def plc_in_mode(cell, mode: int) -> SafetyPlc:
    """Start everything, hold the enabling switch, step the PLC up to ``mode``."""
    plc = cell.cards[1]
    plc.inputs.scanner_distance_m = 3.0
    plc.inputs.enabling_held = True
    cell.nmt(c.NmtCommand.START)
    run_plc(cell, 20)
    for m in range(2, mode + 1):
        cell.nodes[1].sdo[0x2420].raw = m
        run_plc(cell, 10)
    assert plc.monitor.mode == mode and plc.monitor.stop == 0, plc.monitor.mode
    return plc


def test_plc_steps_up_and_commands_the_mode_limit(cell):
    plc_in_mode(cell, 3)
    drive = cell.cards[2]
    assert drive.safety.stop == Stop.NONE and drive.safety.limit_mm_s == 650
    assert cell.cards[4].safety.limit_mm_s == 650
    status = cell.nodes[1].sdo[0x2430]
    assert status[1].raw == 3 and status[5].raw == 650


def test_plc_rejects_a_request_when_the_human_is_too_close(cell):
    plc = plc_in_mode(cell, 2)
    plc.inputs.scanner_distance_m = 1.6  # minus the 0.24 m allowance: below M3's 1.5 m
    mark = cell.mark()
    cell.nodes[1].sdo[0x2420].raw = 3
    run_plc(cell, 5)
    assert plc.monitor.mode == 2
    assert emcys(cell, 1, EventCode.REJECT_HUMAN_TOO_CLOSE, mark)
    assert cell.nodes[1].sdo[0x2430][10].raw == 1  # rejected requests


def test_estop_press_stops_every_drive_within_one_scan(cell):
    plc_in_mode(cell, 3)
    drive = start_enable_csv(cell)
    t_press = cell.clock.now_us
    cell.cards[1].inputs.estop_pressed = True
    run_plc(cell, 3, start=100)
    assert emcys(cell, 1, EventCode.ES_ESTOP_PRESSED)
    gfc = [f for f in cell.frames if f.can_id == s.GFC_ID and f.direction == "tx"]
    assert gfc and gfc[0].t_us - t_press <= 2000  # the next scan (the input is read there)
    for node in (2, 4):
        assert cell.cards[node].safety.stop == Stop.ES
        assert emcys(cell, node, s.SrdoEmcy.GFC)[0].t_us - t_press <= SCT_US
    assert drive.drive.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)


def test_light_curtain_in_m3_is_an_operational_stop(cell):
    plc = plc_in_mode(cell, 3)
    drive = start_enable_csv(cell)
    t_cross = cell.clock.now_us
    plc.inputs.light_curtain_interrupted = True
    run_plc(cell, 30, start=200)
    assert emcys(cell, 1, EventCode.OS_LIGHT_CURTAIN)
    for node in (2, 4):
        device = cell.cards[node]
        assert device.safety.stop == Stop.OS
        stop_emcy = emcys(cell, node, sm.SAFETY_STOP_EMCY)
        assert stop_emcy and stop_emcy[-1].t_us - t_cross <= SCT_US
    assert drive.drive.state is State.OPERATION_ENABLED  # OS keeps power, holds


def test_plc_heartbeat_loss_at_the_consumers(cell):
    plc_in_mode(cell, 3)
    t_silence = cell.clock.now_us
    cell.cards[1].inject("silence")
    run_plc(cell, 40, start=300)
    for node in (2, 4):
        device = cell.cards[node]
        assert device.safety.stop == Stop.ES
        lost = [
            f
            for f in cell.sent(c.EMCY_BASE + node)
            if struct.unpack_from("<H", f.data)[0]
            in (c.EmcyCode.HEARTBEAT_ERROR, s.SrdoEmcy.SCT_EXPIRED)
        ]
        assert lost and lost[0].t_us - t_silence <= SCT_US + 10_000  # after the last frame
        hb = emcys(cell, node, c.EmcyCode.HEARTBEAT_ERROR)
        assert hb and hb[0].data[3] == 1  # node 1's heartbeat


def test_drive_srdo_loss_at_the_plc_stops_the_cell(cell):
    plc = plc_in_mode(cell, 3)
    cell.nmt(c.NmtCommand.ENTER_PRE_OPERATIONAL, 4)  # the card's safe speed stops
    run_plc(cell, 40, start=400)
    assert emcys(cell, 1, s.SrdoEmcy.SCT_EXPIRED)
    assert plc.monitor.stop != 0  # speed monitoring lost: OS
    assert emcys(cell, 1, EventCode.OS_SAFEGUARD_LOST)
    assert cell.cards[2].safety.stop != Stop.NONE


def test_a_stale_force_stream_is_the_ft_safeguard_missing(cell):
    plc = plc_in_mode(cell, 3)
    mark = cell.mark()
    cell.sync(80)  # no force frame for 80 ms > the 50 ms timeout (0x2440:5)
    assert plc.monitor.stop != 0
    assert emcys(cell, 1, EventCode.OS_SAFEGUARD_LOST, mark)
    assert not cell.nodes[1].sdo[0x2400][8].raw  # force input valid = 0


def test_the_mode_selector_is_a_request_on_each_change_of_position(cell):
    plc = plc_in_mode(cell, 1)
    plc.inputs.mode_selector = 2
    run_plc(cell, 5, start=100)
    assert plc.monitor.mode == 2
    cell.nodes[1].sdo[0x2420].raw = 3
    run_plc(cell, 5, start=105)
    assert plc.monitor.mode == 3  # the selector still at 2 is no new request
    plc.inputs.mode_selector = 1  # turned to M1: non-consecutive, through an OS
    run_plc(cell, 200, start=110)
    assert plc.monitor.mode == 1


def test_torque_mode_cannot_clamp_so_the_velocity_loop_holds_the_limit(drives):
    drive = start_and_enable(drives, command=SafetyCommand(1, Stop.NONE, 100, 10))
    sdo = drives.nodes[2].sdo
    for cw in (0x06,):
        sdo[0x6040].raw = cw
    sdo[0x6060].raw = 10  # cyclic synchronous torque
    for cw in (0x07, 0x0F):
        sdo[0x6040].raw = cw
    mark = drives.mark()
    sdo[0x6071].raw = 400  # 0.8 A x 19 N/A = 15 N: far more than 100 mm/s needs
    keep_alive(drives, 600, SafetyCommand(1, Stop.NONE, 100, 10))
    assert abs(drive.motor.velocity_m_s) * 1e3 <= 100.0
    assert abs(drive.motor.velocity_m_s) * 1e3 > 50.0
    assert emcys(drives, 2, sm.SPEED_LIMIT_EXCEEDED_EMCY, mark)


def test_hil_dump_decodes_the_safety_frames():
    from hil.protocols.canopen_decode import CanopenDecoder

    decoder = CanopenDecoder({1: "safety_plc", 2: "bldc_drive"})
    normal, inverted = s.encode_pair(SafetyCommand(2, Stop.OS, 250, 50).pack())
    assert decoder.describe(0x101, normal) == (
        "SRDO node 1 safety command: M2 stop=OS speed limit 250 mm/s, force limit 50 N"
    )
    assert decoder.describe(0x102, inverted) == "SRDO node 1 (inverted copy, 6 bytes)"
    speed = sm.SafeSpeed(120, 250, int(sm.StateBit.COMMAND_VALID | sm.StateBit.CLAMPING))
    assert "120 mm/s, limit in force 250" in decoder.describe(0x103, speed.pack())
    assert decoder.describe(0x001, b"") == "GFC (global fail-safe command)"
    emcy = bytes((0x40, 0xFF, 0x11, 2, 0, 0, 0, 0))
    assert "0xFF40 SCT_EXPIRED" in decoder.describe(0x082, emcy)


def test_the_default_safeguards_are_everything_m1_to_m3_require():
    from hil.protocols import safety_plc_od
    from safety.modes import DEFAULT_MODES, Mode
    from safety.safeguards import Safeguard

    required = 0
    for mode in (Mode.M1, Mode.M2, Mode.M3):
        required |= DEFAULT_MODES[mode].required_safeguards
    assert safety_plc_od.DEFAULT_SAFEGUARDS == required
    assert required & Safeguard.LIGHT_CURTAIN and not required & Safeguard.INTERLOCKED_DOOR


def test_srdos_move_only_in_operational(cell):
    def srdo_frames(since):
        return [f for f in cell.sent(since=since) if s.COB_ID_MIN <= f.can_id <= s.COB_ID_MAX]

    run_plc(cell, 50)
    assert srdo_frames(0) == []  # pre-operational: none
    cell.nmt(c.NmtCommand.START)
    run_plc(cell, 30, start=50)
    assert {f.can_id for f in srdo_frames(0)} == {0x101, 0x102, 0x103, 0x104, 0x107, 0x108}
    cell.nmt(c.NmtCommand.ENTER_PRE_OPERATIONAL)
    mark = cell.mark()
    run_plc(cell, 50, start=80)
    assert srdo_frames(mark) == []
    assert cell.cards[2].safety.stop == Stop.ES  # and the drive has no permission to move
