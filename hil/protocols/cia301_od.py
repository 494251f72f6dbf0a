"""The communication profile area (0x1000-0x1FFF) every virtual CANopen device has.

CiA 301 §7.5.2: device type, error register, pre-defined error field, SYNC and
EMCY COB-IDs, communication cycle period, names and versions, heartbeat
consumer/producer, identity, SDO server parameter, and the PDO communication
and mapping parameters. A PDO's default is given as (COB-ID base, transmission
type, event timer ms, mapping as (index, sub, bits) tuples); ``valid=False``
starts the PDO invalid (COB-ID bit 31 set) on its pre-defined COB-ID.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.protocols import cia301 as c
from hil.protocols.eds import ARRAY, Entry, Obj, record, var

MAX_MAPPED = 8  # mapping entries per PDO (8 x 8-bit granularity)
ERROR_HISTORY_DEPTH = 8  # sub-indices of 0x1003
HEARTBEAT_CONSUMERS = 4  # sub-indices of 0x1016


@dataclass(frozen=True)
class PdoDefault:
    """A PDO's factory configuration."""

    cob_base: int
    valid: bool
    transmission_type: int
    mapping: tuple[tuple[int, int, int], ...]
    event_timer_ms: int = 0
    inhibit_100us: int = 0


def pdo_cob_entry(base: int, valid: bool, transmit: bool) -> Entry:
    """COB-ID entry: $NODEID + base; TPDOs state "no RTR" (bit 30)."""
    flags = (0 if valid else c.COB_ID_INVALID) | (c.COB_ID_NO_RTR if transmit else 0)
    return Entry("COB-ID used by PDO", c.UNSIGNED32, "rw", flags | base, node_relative=True)


def _pdo_objects(comm_index: int, map_index: int, pdo: PdoDefault, transmit: bool) -> list[Obj]:
    comm = {
        1: pdo_cob_entry(pdo.cob_base, pdo.valid, transmit),
        2: Entry("Transmission type", c.UNSIGNED8, "rw", pdo.transmission_type),
    }
    if transmit:
        comm[3] = Entry(
            "Inhibit time", c.UNSIGNED16, "rw", pdo.inhibit_100us, description="multiples of 100 us"
        )
        comm[4] = Entry("Compatibility entry", c.UNSIGNED8, "rw", 0)
        comm[5] = Entry("Event timer", c.UNSIGNED16, "rw", pdo.event_timer_ms, description="ms")
        comm[6] = Entry("SYNC start value", c.UNSIGNED8, "rw", 0)
    else:
        comm[5] = Entry(
            "Event timer",
            c.UNSIGNED16,
            "rw",
            pdo.event_timer_ms,
            description="RPDO deadline monitoring, ms (0 = off)",
        )
    kind = "TPDO" if transmit else "RPDO"
    n = comm_index & 0x1FF
    mapping_entries = {}
    for i in range(MAX_MAPPED):
        index, sub, bits = pdo.mapping[i] if i < len(pdo.mapping) else (0, 0, 0)
        mapping_entries[i + 1] = Entry(
            f"Application object {i + 1}", c.UNSIGNED32, "rw", (index << 16) | (sub << 8) | bits
        )
    mapping = {
        0: Entry(
            "Number of mapped application objects",
            c.UNSIGNED8,
            "rw",
            len(pdo.mapping),
            0,
            MAX_MAPPED,
        ),
        **mapping_entries,
    }
    return [
        record(comm_index, f"{kind} communication parameter {n + 1}", comm),
        Obj(map_index, f"{kind} mapping parameter {n + 1}", 0x9, mapping),
    ]


def communication_objects(
    *,
    device_type: int,
    device_name: str,
    hardware_version: str,
    software_version: str,
    vendor_id: int,
    product_code: int,
    revision: int,
    cycle_period_us: int,
    cycle_period_use: str = "the firmware acts on each SYNC and computes nothing from it",
    heartbeat_ms: int,
    rpdos: list[PdoDefault],
    tpdos: list[PdoDefault],
) -> list[Obj]:
    """All communication profile objects of a device."""
    objs = [
        var(0x1000, Entry("Device type", c.UNSIGNED32, "ro", device_type)),
        var(0x1001, Entry("Error register", c.UNSIGNED8, "ro", 0, pdo_mappable=True)),
        Obj(
            0x1003,
            "Pre-defined error field",
            ARRAY,
            {
                0: Entry(
                    "Number of errors",
                    c.UNSIGNED8,
                    "rw",
                    0,
                    description="write 0 to clear the history; other values abort 0x06090030",
                ),
                **{
                    i: Entry(f"Standard error field {i}", c.UNSIGNED32, "ro", 0)
                    for i in range(1, ERROR_HISTORY_DEPTH + 1)
                },
            },
        ),
        var(0x1005, Entry("COB-ID SYNC message", c.UNSIGNED32, "rw", c.SYNC_ID)),
        var(
            c.COMMUNICATION_CYCLE_PERIOD,
            Entry(
                "Communication cycle period",
                c.UNSIGNED32,
                "rw",
                cycle_period_us,
                description="us; written by the master at configuration (this default until "
                f"then), 0 = not configured; {cycle_period_use}",
            ),
        ),
        var(0x1008, Entry("Manufacturer device name", c.VISIBLE_STRING, "const", device_name)),
        var(
            0x1009,
            Entry("Manufacturer hardware version", c.VISIBLE_STRING, "const", hardware_version),
        ),
        var(
            0x100A,
            Entry("Manufacturer software version", c.VISIBLE_STRING, "const", software_version),
        ),
        var(0x1014, Entry("COB-ID EMCY", c.UNSIGNED32, "rw", c.EMCY_BASE, node_relative=True)),
        Obj(
            0x1016,
            "Consumer heartbeat time",
            ARRAY,
            {
                0: Entry("Highest sub-index supported", c.UNSIGNED8, "const", HEARTBEAT_CONSUMERS),
                **{
                    i: Entry(
                        f"Consumer heartbeat time {i}",
                        c.UNSIGNED32,
                        "rw",
                        0,
                        description="bits 16-23 node ID, bits 0-15 time in ms",
                    )
                    for i in range(1, HEARTBEAT_CONSUMERS + 1)
                },
            },
        ),
        var(
            0x1017,
            Entry("Producer heartbeat time", c.UNSIGNED16, "rw", heartbeat_ms, description="ms"),
        ),
        record(
            0x1018,
            "Identity object",
            {
                1: Entry("Vendor-ID", c.UNSIGNED32, "ro", vendor_id),
                2: Entry("Product code", c.UNSIGNED32, "ro", product_code),
                3: Entry("Revision number", c.UNSIGNED32, "ro", revision),
                4: Entry("Serial number", c.UNSIGNED32, "ro", 0, description="set per node"),
            },
        ),
        Obj(
            0x1029,
            "Error behaviour",
            ARRAY,
            {
                0: Entry("Highest sub-index supported", c.UNSIGNED8, "const", 2),
                1: Entry(
                    "Communication error",
                    c.UNSIGNED8,
                    "rw",
                    1,
                    low=0,
                    high=2,
                    description="heartbeat lost, RPDO deadline missed: 0 pre-operational "
                    "(if operational), 1 no change, 2 stopped",
                ),
                2: Entry(
                    "Device internal error",
                    c.UNSIGNED8,
                    "rw",
                    0,
                    low=0,
                    high=2,
                    description="internal software error (EMCY 0x6100): 0 pre-operational "
                    "(if operational), 1 no change, 2 stopped",
                ),
            },
        ),
        record(
            0x1200,
            "SDO server parameter",
            {
                1: Entry(
                    "COB-ID client to server", c.UNSIGNED32, "ro", c.SDO_RX_BASE, node_relative=True
                ),
                2: Entry(
                    "COB-ID server to client", c.UNSIGNED32, "ro", c.SDO_TX_BASE, node_relative=True
                ),
            },
        ),
    ]
    for n, pdo in enumerate(rpdos):
        objs += _pdo_objects(0x1400 + n, 0x1600 + n, pdo, transmit=False)
    for n, pdo in enumerate(tpdos):
        objs += _pdo_objects(0x1800 + n, 0x1A00 + n, pdo, transmit=True)
    return objs
