"""Bus specs: one string names the wire a side of the cell talks on.

Accepted forms (ARCHITECTURE.md, "The bus"):

- ``virtual:<channel>``  python-can's in-process ``virtual`` interface;
- ``inproc:<channel>``   the lean synchronous in-process bus of
  :mod:`hil.inproc` (what ``hil run`` uses by default: same frames, no
  threads, several times faster);
- ``socketcan:<iface>``  Linux SocketCAN (``vcan0``, ``can0``, ...);
- ``local:<channel>[@<port>]``  the local bus of :mod:`hil.localbus`: a
  cross-process bus on loopback TCP (socketcand raw mode, port 29536 unless
  given) that ``hil up`` serves by default; needs no root and no kernel module.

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
from hil.localbus import DEFAULT_PORT, LocalBus, LocalBusError

ACCEPTED_FORMS = (
    "local:<channel>[@<port>]",
    "virtual:<channel>",
    "inproc:<channel>",
    "socketcan:<iface>",
)
#: what ``hil up`` serves and ``hil host`` joins by default: reachable from other processes
DEFAULT_BUS = "local:cell"
_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,15}$")


class BusSpecError(ValueError):
    """A bus spec that names no wire we can open."""


@dataclass(frozen=True)
class BusSpec:
    kind: str  # local, virtual, inproc, socketcan
    channel: str
    port: int = DEFAULT_PORT  # local bus only

    def __str__(self) -> str:
        if self.kind == "local" and self.port != DEFAULT_PORT:
            return f"local:{self.channel}@{self.port}"
        return f"{self.kind}:{self.channel}"

    @property
    def in_process(self) -> bool:
        return self.kind in ("virtual", "inproc")


def parse_bus_spec(text: str) -> BusSpec:
    kind, sep, channel = str(text).partition(":")
    port = DEFAULT_PORT
    if kind == "local" and "@" in channel:
        channel, _, port_text = channel.partition("@")
        port = int(port_text) if port_text.isdigit() and 1 <= int(port_text) <= 65535 else 0
    if (
        not sep
        or kind not in ("local", "virtual", "inproc", "socketcan")
        or not _NAME.match(channel)
        or not port
    ):
        raise BusSpecError(
            f"unknown bus spec {text!r}; accepted forms: {', '.join(ACCEPTED_FORMS)} "
            "(channel/interface names: letters, digits, _ . -, at most 15 characters; "
            "port 1..65535)"
        )
    return BusSpec(kind, channel, port)


def open_bus(spec: BusSpec | str) -> can.BusABC:
    """Open the python-can bus a spec names."""
    if isinstance(spec, str):
        spec = parse_bus_spec(spec)
    if spec.kind == "inproc":
        return InprocBus(spec.channel)
    if spec.kind == "local":
        try:
            return LocalBus(spec.channel, port=spec.port)
        except LocalBusError as err:
            raise BusSpecError(str(err)) from None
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
    (no Notifier thread); elsewhere canopen's own Notifier reads the bus. Either
    way the network's :class:`drivers.canopen_master.CyclicPdos` sees every frame
    first; on the in-process bus a cyclic TPDO it claimed that nothing in canopen
    subscribes to stops there, and other data frames reach canopen's subscribers
    without a ``can.Message`` (``drivers.canopen_master.feed_synchronously``).
    """
    import canopen

    from drivers.canopen_master import feed_synchronously

    bus = open_bus(spec)
    network = canopen.Network(bus)
    if isinstance(bus, InprocBus):
        feed_synchronously(network, bus)
    else:
        network.connect()
    return network
