"""The CiA 402 bookkeeping both drive kinds share (devices.cia402.Cia402Axis), on raw SDO:
option codes refused alike, axis n of the stepper card at its own index offset."""

import struct

import pytest

from devices.bldc.drive import BldcDrive
from devices.stepper.card import StepperCard
from hil.protocols import cia402 as p
from hil.protocols.cia301 import SdoAbort
from tests.helpers import abort_code, expedited_download, make_cell


def write(cell, index, value, fmt="<h"):
    return abort_code(cell.sdo_raw(expedited_download(index, 0, struct.pack(fmt, value))))


@pytest.fixture(
    params=[(BldcDrive, 3, 0), (StepperCard, 4, 0), (StepperCard, 4, 2)],
    ids=["bldc", "stepper-axis0", "stepper-axis2"],
)
def axis(request):
    factory, node, n = request.param
    cell = make_cell((node,), factory=factory, host_nodes=False)
    yield cell, lambda index: p.axis_index(index, n)
    cell.close()


@pytest.mark.parametrize(
    "index, bad, good", [(p.QUICK_STOP_OPTION, 3, 6), (p.FAULT_REACTION_OPTION, 4, 1)]
)
def test_option_codes_outside_the_state_machine_are_refused_with_0609_0030(axis, index, bad, good):
    cell, at = axis
    assert write(cell, at(index), bad) == SdoAbort.INVALID_VALUE
    assert write(cell, at(index), good) is None


def test_stepper_halt_option_is_checked_on_every_axis():
    cell = make_cell((4,), factory=StepperCard, host_nodes=False)
    try:
        for n in range(4):
            assert write(cell, p.axis_index(p.HALT_OPTION, n), 3) == SdoAbort.INVALID_VALUE
            assert write(cell, p.axis_index(p.HALT_OPTION, n), 2) is None
    finally:
        cell.close()


def test_the_statusword_table_decodes_as_the_cia402_masks_do():
    """``State.from_statusword`` looks bits 0-6 up in a table: for every pattern of bits 0-6
    under several patterns of bits 7-15 it gives the state (or the ValueError) of matching
    each state's (mask, value) in turn (no mask reaches beyond bit 6)."""
    from hil.protocols.cia402 import State

    assert all(mask <= 0x7F for mask, _ in (state.value for state in State))
    high_bits = (0x0000, 0x0080, 0x0200, 0x0400, 0x5500, 0xAA80, 0xFF80)
    for word in (high | low for high in high_bits for low in range(0x80)):
        try:
            expected = State.from_statusword_reference(word)
        except ValueError as err:
            with pytest.raises(ValueError, match=str(err)):
                State.from_statusword(word)
        else:
            assert State.from_statusword(word) is expected
