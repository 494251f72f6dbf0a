"""What the host does as the CANopen NMT master (CiA 301), for every CANopen driver.

A master tells each slave the communication cycle period (0x1006, µs) while
configuring it, so the devices and the host loop agree on the cycle (a device derives
its feed-forward, scan and timer periods from it), and starts the network with one
broadcast NMT command. The JR3-to-CAN bridge speaks its own dialect and has no 0x1006.
"""

from __future__ import annotations

import canopen

from hil.protocols import cia301 as c

COMMUNICATION_CYCLE_PERIOD = 0x1006


def set_cycle_period(node: canopen.RemoteNode, cycle_us: int) -> None:
    """Write the host loop's SYNC period to the slave's 0x1006 (pre-operational)."""
    node.sdo[COMMUNICATION_CYCLE_PERIOD].raw = int(cycle_us)


def start_all_nodes(network: canopen.Network) -> None:
    """One broadcast NMT start: every node enters operational on the same frame."""
    network.nmt.send_command(int(c.NmtCommand.START))


def map_pdo(pdo, indices: list[int], transmission_type: int = 1) -> None:
    """Map ``indices`` (whole objects, in order) into one PDO of a remote node over SDO, with
    its transmission type (1: every SYNC); an empty list leaves the PDO disabled."""
    pdo.clear()
    for index in indices:
        pdo.add_variable(index)
    pdo.trans_type = transmission_type
    pdo.enabled = bool(indices)
    pdo.save()
