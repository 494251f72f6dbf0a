"""The virtual PD3 sensor-array DAQ (CiA 404) on raw frames: dictionary, scaling, autozero,
TPDOs, channel diagnosis and what a fault looks like on the bus."""

import struct

import numpy as np
import pytest

from devices.pd3.daq import Pd3Daq
from hil.protocols import cia301 as c
from hil.protocols import pd3_daq_od as od
from hil.protocols.cia301 import SdoAbort
from tests.helpers import abort_code, expedited_download, make_cell, upload_request

NODE = 16


@pytest.fixture
def cell():
    made = make_cell((NODE,), factory=Pd3Daq, period_us=1000, host_nodes=False)
    yield made
    made.close()


class Bridges:
    """What the world would feed the DAQ: bridge mV and open-circuit flags per channel."""

    def __init__(self):
        self.mv = np.zeros(9)
        self.open = np.zeros(9, dtype=bool)
        self.calls: list[float] = []

    def __call__(self, t_s):
        self.calls.append(t_s)
        return self.mv.copy(), self.open.copy()


def attach(cell) -> Bridges:
    bridges = Bridges()
    cell.card.analog_input = bridges
    return bridges


def read(cell, index, sub=0, fmt="<f"):
    response = cell.sdo_raw(upload_request(index, sub))
    assert response[0] & 0xE0 == 0x40, response.hex()
    return struct.unpack_from(fmt, response, 4)[0]


def write(cell, index, sub, value, fmt="<f"):
    return abort_code(cell.sdo_raw(expedited_download(index, sub, struct.pack(fmt, value))))


def tpdos(cell, since):
    frames = {f.can_id: f.data for f in cell.sent(since=since)}
    values = struct.unpack("<4h", frames[0x190]) + struct.unpack("<4h", frames[0x290])
    last, summary = struct.unpack("<hI", frames[0x390])
    return np.array(values + (last,)), summary


def test_device_type_says_cia_404_analogue_input(cell):
    assert read(cell, 0x1000, fmt="<I") == 0x00020194  # profile 404 in bits 0-15
    assert read(cell, 0x1000, fmt="<I") & 0xFFFF == 404
    assert read(cell, od.AI_PHYSICAL_UNIT_PV, 1, fmt="<I") == 0x00210000  # newton
    assert read(cell, od.AI_ADC_SAMPLE_RATE, fmt="<I") == 1000


def test_process_value_is_the_two_point_scaled_field_value(cell):
    bridges = attach(cell)
    bridges.mv[:] = 350.0  # half of 700 mV per 15 N
    cell.sync(2)
    code = round(350.0 / od.ADC_LSB_MV)
    assert read(cell, od.AI_INPUT_FV_INT16, 1, fmt="<h") == code
    assert read(cell, od.AI_INPUT_FV, 1) == pytest.approx(code * od.ADC_LSB_MV, rel=1e-6)
    assert read(cell, od.AI_INPUT_PV, 1) == pytest.approx(code * od.ADC_LSB_MV / 700 * 15, rel=1e-6)
    assert write(cell, od.AI_SCALING_2_FV, 1, 500.0) is None  # this sensor: 500 mV per FS
    assert read(cell, od.AI_INPUT_PV, 1) == pytest.approx(code * od.ADC_LSB_MV / 500 * 15, rel=1e-6)


def test_tpdos_carry_nine_process_values_in_mn_and_the_status_summary(cell):
    bridges = attach(cell)
    bridges.mv[:] = np.arange(1, 10) * 70.0  # 1.5 N per channel step
    cell.nmt(c.NmtCommand.START, NODE)
    mark = cell.mark()
    cell.sync(1)
    values, summary = tpdos(cell, mark)
    assert values == pytest.approx(np.arange(1, 10) * 1500, abs=1)
    assert summary == 0


def test_autozero_needs_the_signature_and_zeroes_the_channel(cell):
    bridges = attach(cell)
    bridges.mv[:] = 100.0
    cell.sync(2)
    assert write(cell, od.AI_AUTOZERO, 3, 0x12345678, fmt="<I") == SdoAbort.CANNOT_STORE
    assert read(cell, od.AI_INPUT_PV, 3) == pytest.approx(100 / 700 * 15, abs=1e-3)
    assert write(cell, od.AI_AUTOZERO, 3, od.AUTOZERO_SIGNATURE, fmt="<I") is None
    assert read(cell, od.AI_INPUT_PV, 3) == pytest.approx(0.0, abs=1e-9)
    assert read(cell, od.AI_INPUT_OFFSET, 3) == pytest.approx(100 / 700 * 15, abs=1e-3)
    bridges.mv[2] = 170.0
    cell.sync(1)
    assert read(cell, od.AI_INPUT_PV, 3) == pytest.approx(70 / 700 * 15, abs=1e-3)


def test_equal_scaling_points_are_refused(cell):
    assert write(cell, od.AI_SCALING_2_FV, 1, 0.0) == SdoAbort.INVALID_VALUE
    assert read(cell, od.AI_SCALING_2_FV, 1) == pytest.approx(700.0)


def test_adc_samples_on_the_sample_rate_grid_of_device_time(cell):
    bridges = attach(cell)
    assert write(cell, od.AI_ADC_SAMPLE_RATE, 0, 250, fmt="<I") is None
    before = len(bridges.calls)
    cell.sync(2)  # 2 ms at 250 us: 8 samples
    assert len(bridges.calls) - before == 8
    assert all(round(t * 1e6) % 250 == 0 for t in bridges.calls[before:])


def test_open_circuit_sets_not_valid_sends_emcy_and_clears(cell):
    bridges = attach(cell)
    cell.nmt(c.NmtCommand.START, NODE)
    mark = cell.mark()
    bridges.open[4] = True
    bridges.mv[4] = 0.0
    cell.sync(1)
    values, summary = tpdos(cell, mark)
    assert summary == 1 << 4
    emcy = cell.sent(0x80 + NODE, mark)
    assert emcy and emcy[0].data[:2] == b"\x00\x50" and emcy[0].data[3:5] == b"\x05\x01"
    assert read(cell, od.AI_STATUS, 5, fmt="<B") == od.STATUS_NOT_VALID
    bridges.open[4] = False
    mark = cell.mark()
    cell.sync(1)
    assert cell.sent(0x80 + NODE, mark)[0].data[:3] == b"\x00\x00\x00"
    assert read(cell, od.AI_STATUS, 5, fmt="<B") == 0


def test_a_saturated_bridge_reads_overload_at_the_adc_rail(cell):
    bridges = attach(cell)
    bridges.mv[0], bridges.mv[1] = 5000.0, -5000.0
    cell.nmt(c.NmtCommand.START, NODE)
    mark = cell.mark()
    cell.sync(1)
    _values, summary = tpdos(cell, mark)
    assert summary == (1 << 16) | (1 << 17)
    assert read(cell, od.AI_STATUS, 1, fmt="<B") == od.STATUS_POSITIVE_OVERLOAD
    assert read(cell, od.AI_STATUS, 2, fmt="<B") == od.STATUS_NEGATIVE_OVERLOAD


def test_a_channel_switched_off_holds_its_value_and_reads_not_valid(cell):
    bridges = attach(cell)
    bridges.mv[:] = 70.0
    cell.sync(1)
    assert write(cell, od.AI_OPERATING_MODE, 2, 0, fmt="<B") is None
    bridges.mv[:] = 140.0
    cell.sync(1)
    assert read(cell, od.AI_INPUT_PV, 2) == pytest.approx(1.5, abs=1e-3)
    assert read(cell, od.AI_INPUT_PV, 1) == pytest.approx(3.0, abs=1e-3)
    assert read(cell, od.AI_STATUS, 2, fmt="<B") == od.STATUS_NOT_VALID
    assert write(cell, od.AI_OPERATING_MODE, 2, 2, fmt="<B") == SdoAbort.VALUE_TOO_HIGH


def test_process_values_are_read_only_and_decimal_digits_limited(cell):
    assert write(cell, od.AI_INPUT_PV, 1, 1.0) == SdoAbort.WRITE_OF_READ_ONLY
    assert write(cell, od.AI_DECIMAL_DIGITS_PV, 1, 5, fmt="<B") == SdoAbort.VALUE_TOO_HIGH
