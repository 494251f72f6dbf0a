"""Object dictionary of the safety PLC (node 1): CANopen + CANopen Safety (SRDO, GFC).

The modular safety PLC of the human-robot cell: the safety sensing devices are
wired to its inputs, it evaluates the safety modes M1..M4 (``safety.modes``)
and tells every drive what is allowed through one command SRDO. Payloads and
timing of the SRDOs: ``hil.protocols.safe_motion``.

SRDOs (0x1301.., 0x1381.., 0x13FE, 0x13FF; ``hil.protocols.srdo_od``):

- SRDO 1, produced: the command (0x2300 / 0x2301), refresh 10 ms and at once
  on every change; default COB-IDs 0x0FF + 2 x node-ID / 0x100 + 2 x node-ID
  (0x101 / 0x102 for node 1), set by the device;
- SRDO 2..6, consumed: the safe speeds of the monitored drives (default nodes
  2..6, their SRDO 1 at 0x103/0x104 .. 0x10B/0x10C), SCT 25 ms, SRVT 5 ms,
  into 0x2320 + 2k / 0x2321 + 2k. 0x2330 lists which node each one is. A
  consumer in its safe state means the PLC has lost that drive's speed: the
  "speed monitoring" safeguard is missing, which stops the cell (OS) and keeps
  every mode from being entered until the drive is back (NMT restart of the
  PLC's SRDOs, i.e. of the PLC).

Inputs. Wired (the world drives them): e-stop, enabling switch, mode
selector, light curtain, safety mats, laser scanner (nearest human distance),
all in 0x2400. From the bus, a **monitored non-safe input**: the contact force
from the JR3 F/T sensor's force frames (0x600 + its node, full scales in
0x2440). It is single-channel, not an SRDO, has no SCT and cannot be trusted
for a safety function on its own; the PLC uses it as the source's "exerted
force" value and treats a stale stream (no frame for 0x2440:5 ms) as the F/T
sensor safeguard missing. Its value is |F| of the three force components.

Separation. The scanner distance minus v_h x T_r (0x2450: approach speed,
response time; ISO 13855's S = K x T) is the distance the modes are judged by,
so a mode steps down before the person reaches its border.

Scan watchdog (0x2460): sub 1 the longest time the PLC's scan may go without
completing (ms, 1..24, default 5; written only in pre-operational); sub 2 reads
1 once it has expired. Expired, the PLC produces no SRDO and runs no scan
until an NMT reset node, so every drive's consumer reaches its safe state one
SCT (25 ms) after the last pair (``devices.safety_plc.plc`` says why these
numbers and why EMCY 0x6010).

Host interface: 0x2420 mode request (each write is one request, also by RPDO
1), status 0x2430 in TPDO 1 (mode, stop, level, pending, speed limit, arm
speed) and TPDO 2 (distance, contact force, last event, rejected requests),
synchronous every SYNC. EMCY on every event of the monitor, with the codes of
``safety.modes.EventCode`` (0xFF10..0xFF31): stop causes are active errors
until the stop is released; information and rejections are single EMCYs.
"""

from __future__ import annotations

from hil.protocols import cia301 as c
from hil.protocols import safe_motion as sm
from hil.protocols import srdo
from hil.protocols.cia301_od import PdoDefault, communication_objects
from hil.protocols.eds import ARRAY, DeviceInfo, Entry, Obj, record, var
from hil.protocols.srdo_od import SrdoDefault, data_object, srdo_objects

VENDOR_ID = 0x0000_0F1E
PRODUCT_CODE = 0x0000_5A01
REVISION = 0x0001_0000

MONITORED_NODES = (2, 3, 4, 5, 6)
#: 0x2410 default: every safeguard modes M1..M3 require (bits of ``safety.safeguards``:
#: enabling switch, e-stop circuit, speed and separation monitoring, F/T sensor, laser
#: scanner, light curtain, fence, warning light, floor marking, acoustic signal,
#: trained operator, access authorisation; a test checks it against those names)
DEFAULT_SAFEGUARDS = 0x9717F
MAX_MONITORED = 5
DRIVE_SPEED_BASE = 0x2320  # drive k: 0x2320 + 2k normal, 0x2321 + 2k inverted
MONITORED_DRIVES = 0x2330
INPUTS = 0x2400
SAFEGUARDS_INSTALLED = 0x2410
SAFEGUARDS_EFFECTIVE = 0x2411
MODE_REQUEST = 0x2420
STATUS = 0x2430
FORCE_INPUT = 0x2440
SEPARATION = 0x2450
SCAN_WATCHDOG = 0x2460
#: 0x2460:1 default (ms): above a scan period (1 ms by 0x1006, 4 ms in cell_safety),
#: below half the 10 ms refresh (at most one stale pair follows a freeze)
SCAN_WATCHDOG_MS = 5
#: 0x2460:1 limit (ms): below the consumers' SCT, or a frozen PLC would be found later
#: by the watchdog than a silent one by the drives
SCAN_WATCHDOG_MAX_MS = sm.SCT_MS - 1

INPUT_FIELDS = {
    1: ("E-stop pressed", 8),
    2: ("Enabling switch held", 8),
    3: ("Mode selector", 8),
    4: ("Light curtain interrupted", 8),
    5: ("Safety mat occupied", 8),
    6: ("Scanner distance", 16),
    7: ("Contact force", 16),
    8: ("Force input valid", 8),
}
STATUS_FIELDS = {
    1: ("Active mode", 8),
    2: ("Stop request", 8),
    3: ("Interaction level", 8),
    4: ("Pending mode", 8),
    5: ("Speed limit", 16),
    6: ("Force limit", 16),
    7: ("Human distance", 16),
    8: ("Arm speed", 16),
    9: ("Last event", 16),
    10: ("Rejected requests", 16),
    11: ("Stops", 16),
    12: ("Contact force", 16),
}
_UNITS = {6: "mm", 7: "0.1 N"}
_STATUS_UNITS = {
    5: "mm/s (0 while stopped)",
    6: "N",
    7: "mm, the scanner's",
    8: "mm/s",
    9: "EMCY code",
    12: "0.1 N",
    4: "0 none",
    2: "0 none, 1 OS, 2 ES",
}

DEVICE_INFO = DeviceInfo(
    vendor_name="HIL virtual devices",
    vendor_number=VENDOR_ID,
    product_name="Safety PLC",
    product_number=PRODUCT_CODE,
    revision_number=REVISION,
    order_code="HIL-SPLC1",
    n_rpdo=1,
    n_tpdo=2,
    description="Modular safety PLC: safety modes, interaction levels, SRDO command to drives",
)


def drive_speed_index(k: int) -> int:
    """Normal object of the k-th monitored drive's safe speed (k = 0..4)."""
    return DRIVE_SPEED_BASE + 2 * k


def _types(bits: int) -> int:
    return {8: c.UNSIGNED8, 16: c.UNSIGNED16, 32: c.UNSIGNED32}[bits]


def srdo_defaults() -> list[SrdoDefault]:
    defaults = [
        SrdoDefault(
            srdo.DIRECTION_TX,
            sm.REFRESH_MS,
            sm.SRVT_MS,
            (0, 0),
            sm.command_mapping(),
            "safety command, produced",
        )
    ]
    for k, node in enumerate(MONITORED_NODES):
        defaults.append(
            SrdoDefault(
                srdo.DIRECTION_RX,
                sm.SCT_MS,
                sm.SRVT_MS,
                srdo.default_cob_ids(1, node),
                sm.safe_speed_mapping(drive_speed_index(k)),
                f"safe speed of node {node}, consumed",
            )
        )
    return defaults


def _application_objects() -> list[Obj]:
    objs = [
        data_object(
            sm.SAFETY_COMMAND,
            "Safety command",
            sm.COMMAND_FIELDS,
            "ro",
            "as sent in SRDO 1 (hil.protocols.safe_motion)",
        ),
        data_object(
            sm.SAFETY_COMMAND_INVERTED, "Safety command (inverted)", sm.COMMAND_FIELDS, "ro"
        ),
    ]
    for k, node in enumerate(MONITORED_NODES):
        objs.append(
            data_object(
                drive_speed_index(k),
                f"Drive {k} safe speed",
                sm.SAFE_SPEED_FIELDS,
                "ro",
                "mm/s; as received",
            )
        )
        objs.append(
            data_object(
                drive_speed_index(k) + 1,
                f"Drive {k} safe speed (inverted)",
                sm.SAFE_SPEED_FIELDS,
                "ro",
            )
        )
    objs.append(
        Obj(
            MONITORED_DRIVES,
            "Monitored drives",
            ARRAY,
            {
                0: Entry("Highest sub-index supported", c.UNSIGNED8, "const", MAX_MONITORED),
                **{
                    k + 1: Entry(
                        f"Node of SRDO {k + 2}",
                        c.UNSIGNED8,
                        "ro",
                        node,
                        description="0 = SRDO not used",
                    )
                    for k, node in enumerate(MONITORED_NODES)
                },
            },
        )
    )
    objs.append(
        record(
            INPUTS,
            "Safety inputs",
            {
                sub: Entry(
                    name,
                    _types(bits),
                    "ro",
                    0,
                    pdo_mappable=True,
                    description=_UNITS.get(
                        sub, "0/1" if bits == 8 and sub != 3 else "mode 1..4, 0 = none"
                    ),
                )
                for sub, (name, bits) in INPUT_FIELDS.items()
            },
        )
    )
    objs.append(
        var(
            SAFEGUARDS_INSTALLED,
            Entry(
                "Safeguards installed",
                c.UNSIGNED32,
                "rw",
                DEFAULT_SAFEGUARDS,
                description="bit pattern of safety.safeguards (set per cell); only in "
                "pre-operational",
            ),
        )
    )
    objs.append(
        var(
            SAFEGUARDS_EFFECTIVE,
            Entry(
                "Safeguards effective",
                c.UNSIGNED32,
                "ro",
                0,
                pdo_mappable=True,
                description="installed minus those failing now (speed monitoring, F/T sensor)",
            ),
        )
    )
    objs.append(
        var(
            MODE_REQUEST,
            Entry(
                "Mode request",
                c.UNSIGNED8,
                "rw",
                0,
                0,
                4,
                pdo_mappable=True,
                description="1..4 = M1..M4; each write is one request, judged at the next "
                "scan; 0 = none",
            ),
        )
    )
    objs.append(
        record(
            STATUS,
            "Safety status",
            {
                sub: Entry(
                    name,
                    _types(bits),
                    "ro",
                    0,
                    pdo_mappable=True,
                    description=_STATUS_UNITS.get(sub, ""),
                )
                for sub, (name, bits) in STATUS_FIELDS.items()
            },
        )
    )
    objs.append(
        record(
            FORCE_INPUT,
            "Force input (monitored, non-safe)",
            {
                1: Entry(
                    "JR3 bridge node",
                    c.UNSIGNED8,
                    "rw",
                    0x20,
                    0,
                    127,
                    description="force frames 0x600 + node; 0 = no force input",
                ),
                2: Entry("Full scale Fx", c.UNSIGNED16, "rw", 200, 1, description="N"),
                3: Entry("Full scale Fy", c.UNSIGNED16, "rw", 200, 1, description="N"),
                4: Entry("Full scale Fz", c.UNSIGNED16, "rw", 400, 1, description="N"),
                5: Entry(
                    "Stale timeout",
                    c.UNSIGNED16,
                    "rw",
                    50,
                    1,
                    description="ms without a force frame: F/T sensor safeguard missing",
                ),
            },
        )
    )
    objs.append(
        record(
            SEPARATION,
            "Separation allowance",
            {
                1: Entry(
                    "Human approach speed",
                    c.UNSIGNED16,
                    "rw",
                    1600,
                    0,
                    description="mm/s (ISO 13855 walking speed)",
                ),
                2: Entry(
                    "Response time",
                    c.UNSIGNED16,
                    "rw",
                    150,
                    0,
                    description="ms: the modes see the scanner distance minus speed x time",
                ),
            },
        )
    )
    objs.append(
        record(
            SCAN_WATCHDOG,
            "Scan watchdog",
            {
                1: Entry(
                    "Watchdog time",
                    c.UNSIGNED16,
                    "rw",
                    SCAN_WATCHDOG_MS,
                    1,
                    SCAN_WATCHDOG_MAX_MS,
                    description="ms without a completed scan: SRDOs stop, EMCY 0x6010; only "
                    "in pre-operational",
                ),
                2: Entry(
                    "Expired",
                    c.UNSIGNED8,
                    "ro",
                    0,
                    description="1: no scan, no SRDO until NMT reset node",
                ),
            },
        )
    )
    return objs


def objects() -> list[Obj]:
    status = [(STATUS, sub, bits) for sub, (_n, bits) in STATUS_FIELDS.items()]
    by_sub = {sub: (STATUS, sub, bits) for _i, sub, bits in status}
    tpdos = [
        PdoDefault(0x180, True, 1, tuple(by_sub[s] for s in (1, 2, 3, 4, 5, 8))),
        PdoDefault(0x280, True, 1, tuple(by_sub[s] for s in (7, 12, 9, 10))),
    ]
    rpdos = [PdoDefault(0x200, True, 255, ((MODE_REQUEST, 0, 8),))]
    objs = communication_objects(
        device_type=0x0000_0000,  # no CiA device profile
        device_name="HIL safety PLC",
        hardware_version="SPLC1 rev A (virtual)",
        software_version="hil 0.1",
        vendor_id=VENDOR_ID,
        product_code=PRODUCT_CODE,
        revision=REVISION,
        cycle_period_us=1000,
        heartbeat_ms=10,
        rpdos=rpdos,
        tpdos=tpdos,
    )
    return objs + srdo_objects(srdo_defaults()) + _application_objects()
