"""Fixtures for the vcan tier: the interface to use and python-can buses on it.

Tests here run on a real Linux CAN stack (see tests/conftest.py for where and
how); these fixtures skip, with the reason, when the interface is absent.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

VCAN_IFACE = "vcan0"


@pytest.fixture
def vcan_iface() -> str:
    """The name of the vcan interface the tier runs on."""
    if not Path("/sys/class/net", VCAN_IFACE).exists():
        pytest.skip(f"no {VCAN_IFACE} interface in this kernel")
    return VCAN_IFACE


@pytest.fixture
def open_socketcan_bus(vcan_iface):
    """Factory for python-can socketcan buses on vcan_iface; all are shut down after the test."""
    buses: list[can.BusABC] = []

    def open_bus(**kwargs) -> can.BusABC:
        bus = can.Bus(interface="socketcan", channel=vcan_iface, **kwargs)
        buses.append(bus)
        return bus

    yield open_bus
    for bus in buses:
        bus.shutdown()
