"""Bus specs: one string names the wire a side of the cell talks on.

Accepted forms (ARCHITECTURE.md, "The bus"):

- ``virtual:<channel>``  python-can's in-process ``virtual`` interface;
- ``inproc:<channel>``   the lean synchronous in-process bus of
  :mod:`hil.inproc` (what ``hil run`` uses by default: same frames, no
  threads, several times faster);
- ``socketcan:<iface>``  Linux SocketCAN (``vcan0``, ``can0``, ...).

One python-can Bus is opened per process side; frames are dispatched by CAN-ID
above it (``hil.dispatch`` on the device side, ``canopen.Network`` on the
host side), never one Bus per device.
"""

from __future__ import annotations

import re
import socket
from dataclasses import dataclass

import can

from hil.inproc import InprocBus

ACCEPTED_FORMS = ("virtual:<channel>", "inproc:<channel>", "socketcan:<iface>")
DEFAULT_BUS = "virtual:cell"
_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,15}$")


class BusSpecError(ValueError):
    """A bus spec that names no wire we can open."""


@dataclass(frozen=True)
class BusSpec:
    kind: str  # virtual, inproc, socketcan
    channel: str

    def __str__(self) -> str:
        return f"{self.kind}:{self.channel}"

    @property
    def in_process(self) -> bool:
        return self.kind in ("virtual", "inproc")


def parse_bus_spec(text: str) -> BusSpec:
    kind, sep, channel = str(text).partition(":")
    if not sep or kind not in ("virtual", "inproc", "socketcan") or not _NAME.match(channel):
        raise BusSpecError(
            f"unknown bus spec {text!r}; accepted forms: {', '.join(ACCEPTED_FORMS)} "
            "(channel/interface names: letters, digits, _ . -, at most 15 characters)"
        )
    return BusSpec(kind, channel)


def open_bus(spec: BusSpec | str) -> can.BusABC:
    """Open the python-can bus a spec names."""
    if isinstance(spec, str):
        spec = parse_bus_spec(spec)
    if spec.kind == "inproc":
        return InprocBus(spec.channel)
    if spec.kind == "virtual":
        return can.Bus(interface="virtual", channel=spec.channel, receive_own_messages=False)
    if not hasattr(socket, "AF_CAN"):
        raise BusSpecError(f"{spec}: this Python has no AF_CAN support (not Linux?)")
    try:
        return can.Bus(interface="socketcan", channel=spec.channel, receive_own_messages=False)
    except OSError as err:
        raise BusSpecError(
            f"{spec}: cannot open SocketCAN interface {spec.channel!r}: {err.strerror or err} "
            "(does the kernel have AF_CAN and is the interface up? "
            "see README, 'Real SocketCAN tier')"
        ) from err


def open_network(spec: BusSpec | str):
    """A host-side ``canopen.Network`` on the bus a spec names.

    On the in-process bus frames reach the network's listeners synchronously
    (no Notifier thread); elsewhere canopen's own Notifier reads the bus.
    """
    import canopen

    bus = open_bus(spec)
    network = canopen.Network(bus)
    if isinstance(bus, InprocBus):
        listeners = network.listeners

        def deliver(msg: can.Message) -> None:
            for listener in listeners:
                listener.on_message_received(msg)

        bus.on_frame = deliver
    else:
        network.connect()
    return network
