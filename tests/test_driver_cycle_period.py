"""Drivers tell each CANopen device the host loop's cycle period (0x1006) at configuration,
as an NMT master does, so the devices and the cell agree on the cycle."""

from __future__ import annotations

import pytest

from devices.bldc.drive import BldcDrive
from devices.pd3.daq import Pd3Daq
from devices.stepper.card import StepperCard
from drivers.bldc_drive import BldcDriveDriver
from drivers.canopen_master import COMMUNICATION_CYCLE_PERIOD
from drivers.pd3_daq import Pd3DaqDriver
from drivers.stepper_card import StepperCardDriver
from hil.bus import open_bus, open_network
from hil.clock import SteppedClock
from hil.device_side import DeviceSide
from hil.protocols import bldc_drive_od as od
from tests.helpers import fresh_channel

CYCLE_US = 4000


@pytest.fixture
def bus():
    channel = fresh_channel()
    clock = SteppedClock(CYCLE_US)
    devices = [BldcDrive(2, clock), StepperCard(4, clock), Pd3Daq(16, clock)]
    side = DeviceSide(open_bus(f"inproc:{channel}"), clock, devices)
    side.start()
    network = open_network(f"inproc:{channel}")
    yield network
    network.disconnect()
    side.stop()


def test_each_canopen_driver_writes_the_cycle_period_when_it_configures(bus):
    drive, card, daq = (
        BldcDriveDriver(bus, 2),
        StepperCardDriver(bus, 4, n_axes=1),
        Pd3DaqDriver(bus, 16),
    )
    for driver in (drive, card, daq):
        assert driver.node.sdo[COMMUNICATION_CYCLE_PERIOD].raw != CYCLE_US  # the EDS default
    drive.configure(od.VOLTAGE_MODE, cycle_us=CYCLE_US)
    card.configure_cyclic_state(cycle_us=CYCLE_US)
    daq.configure(cycle_us=CYCLE_US)
    for driver in (drive, card, daq):
        assert driver.node.sdo[COMMUNICATION_CYCLE_PERIOD].raw == CYCLE_US
