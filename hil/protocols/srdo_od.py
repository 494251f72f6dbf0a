"""EDS objects of CANopen Safety (CiA 304): SRDO parameters, configuration flag, signatures.

Every device kind with SRDOs declares them here, so the layout is one place:
0x1301+n-1 communication parameter, 0x1381+n-1 mapping (16 entries: eight
normal/inverted pairs), 0x13FE configuration valid, 0x13FF signatures (sub n
for SRDO n). ``hil.protocols.srdo`` documents the meaning of each sub-index.

Node-dependent defaults. SRDO 1's default COB-IDs are 0x0FF + 2 x node-ID and
0x100 + 2 x node-ID; an EDS can only say ``$NODEID + constant``, so the EDS
gives 0 for them and the device sets the effective values at every reset
(its commissioned configuration, as if restored from non-volatile memory),
together with the matching signatures and 0x13FE = 0xA5. The ``SrdoDefault``
here is what the EDS shows: direction, times and mapping, and the COB-IDs
that do not depend on the node (a consumer of another node's SRDO).
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.protocols import cia301 as c
from hil.protocols import srdo
from hil.protocols.eds import ARRAY, Entry, Obj, record, var

MAX_MAPPED = 16


@dataclass(frozen=True)
class SrdoDefault:
    """What the EDS lists for one SRDO (see the module docstring for node-relative IDs)."""

    direction: int = srdo.DIRECTION_INVALID
    cycle_time_ms: int = 0
    srvt_ms: int = 0
    cob_ids: tuple[int, int] = (0, 0)
    mapping: tuple[int, ...] = ()
    name: str = ""


def srdo_objects(defaults: list[SrdoDefault]) -> list[Obj]:
    """0x1301+, 0x1381+, 0x13FE and 0x13FF for ``len(defaults)`` SRDOs."""
    objs: list[Obj] = []
    for n, d in enumerate(defaults, start=1):
        what = f"SRDO {n}" + (f" ({d.name})" if d.name else "")
        objs.append(
            record(
                srdo.comm_param_index(n),
                f"{what} communication parameter",
                {
                    1: Entry(
                        "Information direction",
                        c.UNSIGNED8,
                        "rw",
                        d.direction,
                        0,
                        2,
                        description="0 invalid (not used), 1 transmit (produce), 2 receive "
                        "(consume); only in pre-operational",
                    ),
                    2: Entry(
                        "Refresh time / SCT",
                        c.UNSIGNED16,
                        "rw",
                        d.cycle_time_ms,
                        1,
                        description="ms: producer refresh time, consumer safeguard cycle time",
                    ),
                    3: Entry(
                        "SRVT",
                        c.UNSIGNED8,
                        "rw",
                        d.srvt_ms,
                        1,
                        description="ms: largest gap between normal and inverted frame",
                    ),
                    4: Entry(
                        "Transmission type",
                        c.UNSIGNED8,
                        "rw",
                        srdo.TRANSMISSION_TYPE,
                        description="always 254; other values abort 0x06090030",
                    ),
                    5: Entry(
                        "COB-ID 1 (normal)",
                        c.UNSIGNED32,
                        "rw",
                        d.cob_ids[0],
                        description="odd CAN-ID in 0x101..0x17F (SRDO 1: default 0x0FF + "
                        "2 x node-ID, set by the device)",
                    ),
                    6: Entry(
                        "COB-ID 2 (inverted)",
                        c.UNSIGNED32,
                        "rw",
                        d.cob_ids[1],
                        description="COB-ID 1 + 1",
                    ),
                },
            )
        )
        entries = {
            i: Entry(
                f"{'Normal' if i % 2 else 'Inverted'} object {(i + 1) // 2}",
                c.UNSIGNED32,
                "rw",
                d.mapping[i - 1] if i <= len(d.mapping) else 0,
            )
            for i in range(1, MAX_MAPPED + 1)
        }
        objs.append(
            Obj(
                srdo.mapping_index(n),
                f"{what} mapping parameter",
                0x9,
                {
                    0: Entry(
                        "Number of mapped objects",
                        c.UNSIGNED8,
                        "rw",
                        len(d.mapping),
                        0,
                        MAX_MAPPED,
                        description="even: normal and inverted entries alternate",
                    ),
                    **entries,
                },
            )
        )
    objs.append(
        var(
            srdo.CONFIG_VALID_INDEX,
            Entry(
                "Configuration valid",
                c.UNSIGNED8,
                "rw",
                0,
                description="0xA5 = the SRDO configuration is valid (checked at NMT start); any "
                "write to 0x1301+/0x1381+ resets it to 0; other values than 0 and 0xA5 "
                "abort 0x06090030",
            ),
        )
    )
    objs.append(
        Obj(
            srdo.SIGNATURE_INDEX,
            "Safety configuration checksum",
            ARRAY,
            {
                0: Entry("Highest sub-index supported", c.UNSIGNED8, "const", len(defaults)),
                **{
                    n: Entry(
                        f"Checksum SRDO {n}",
                        c.UNSIGNED16,
                        "rw",
                        0,
                        description="CRC-16-CCITT of SRDO n's parameters (hil.protocols.srdo)",
                    )
                    for n in range(1, len(defaults) + 1)
                },
            },
        )
    )
    return objs


def data_object(index: int, name: str, fields, access: str, description: str = "") -> Obj:
    """A record of SRDO-mappable safety data (``fields``: (sub, name, bits))."""
    types = {8: c.UNSIGNED8, 16: c.UNSIGNED16, 32: c.UNSIGNED32}
    return record(
        index,
        name,
        {
            sub: Entry(field, types[bits], access, 0, pdo_mappable=True, description=description)
            for sub, field, bits in fields
        },
    )
