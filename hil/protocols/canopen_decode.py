"""What a CANopen frame means: NMT, SYNC, EMCY, PDOs by EDS mapping, SDO, heartbeat.

Used by ``hil dump`` and by replay divergence reports; both sides of the wire
could use it (it imports only ``hil.protocols``). A :class:`CanopenDecoder`
knows the device kind of each node (node ID -> EDS stem) and starts from the
PDO communication and mapping defaults of each node's EDS (``load_od``).

PDO remapping is followed: an expedited SDO download to a PDO communication
(0x1400-0x15FF, 0x1800-0x19FF) or mapping (0x1600-0x17FF, 0x1A00-0x1BFF)
object takes effect when the server confirms it, as on the device; feed the
decoder every frame in order (:meth:`CanopenDecoder.observe` is cheap for
frames that are not SDO). Remaps by segmented or block SDO, or done before the
recording started, are not seen: such PDOs are decoded by the last mapping
known. Only byte-aligned mappings are decoded field by field.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from hil.protocols import cia301 as c
from hil.protocols import jr3_can, safe_motion, srdo

_SAFE_MOTION_EMCY = {
    safe_motion.SPEED_LIMIT_EXCEEDED_EMCY: "SPEED_LIMIT_EXCEEDED",
    safe_motion.SAFETY_STOP_EMCY: "SAFETY_STOP",
}


def _enum_name(enum_cls, value: int) -> str | None:
    try:
        return enum_cls(value).name
    except ValueError:
        return None


@dataclass
class _Pdo:
    kind: str  # "TPDO" or "RPDO"
    number: int  # 1..
    node: int
    cob_id: int  # raw 0x18xx:01 / 0x14xx:01 value
    count: int
    entries: dict[int, int] = field(default_factory=dict)  # sub -> index<<16 | sub<<8 | bits

    @property
    def valid(self) -> bool:
        return not self.cob_id & c.COB_ID_INVALID

    def mapping(self) -> list[tuple[int, int, int]]:
        out = []
        for k in range(1, self.count + 1):
            value = self.entries.get(k, 0)
            out.append((value >> 16, (value >> 8) & 0xFF, value & 0xFF))
        return out


#: device kinds that speak no CANopen (their own dialect in the CANopen ID space):
#: kind -> the describer of one node's frames
DIALECTS = {jr3_can.KIND: jr3_can.FrameDescriber}


class _Node:
    """What the decoder knows of one node's dictionary."""

    def __init__(self, node_id: int, kind: str | None):
        self.node_id = node_id
        self.kind = kind
        self.od = None
        self.cia402 = False
        self.pdos: dict[int, _Pdo] = {}  # communication index (0x14xx/0x18xx) -> PDO
        self.dialect = None  # a node that is no CANopen node: its frames' decoder
        #: the object SRDO 1 carries (its first mapped object, by the EDS), if it has one
        self.srdo1_object: int | None = None
        if kind is None:
            return
        if kind in DIALECTS:
            self.dialect = DIALECTS[kind](node_id)
            return
        from hil.protocols.eds import load_od

        self.od = load_od(kind, node_id)
        try:
            self.cia402 = self.od[0x1000].default & 0xFFFF == 402
        except KeyError:
            pass
        srdo1 = self.od.get(srdo.mapping_index(1))
        if srdo1 is not None and 1 in srdo1.subindices:
            self.srdo1_object = int(srdo1[1].default or 0) >> 16 or None
        for base_comm, base_map, pdo_kind in ((0x1800, 0x1A00, "TPDO"), (0x1400, 0x1600, "RPDO")):
            for n in range(512):
                if base_comm + n not in self.od:
                    break
                comm, mapping = self.od[base_comm + n], self.od.get(base_map + n)
                pdo = _Pdo(
                    pdo_kind,
                    n + 1,
                    node_id,
                    int(comm[1].default or 0),
                    int(mapping[0].default or 0) if mapping is not None else 0,
                )
                if mapping is not None:
                    for sub in mapping.subindices:
                        if sub:
                            pdo.entries[sub] = int(mapping[sub].default or 0)
                self.pdos[base_comm + n] = pdo

    def entry(self, index: int, sub: int):
        """The OD variable at index:sub, or None."""
        if self.od is None or index not in self.od:
            return None
        obj = self.od[index]
        if hasattr(obj, "subindices"):
            return obj.subindices.get(sub)
        return obj if sub == 0 else None

    def name(self, index: int, sub: int) -> str:
        var = self.entry(index, sub)
        if var is None:
            return ""
        obj = self.od[index]
        name = var.name if obj is var else f"{obj.name}.{var.name}"
        if self.cia402 and 0x6000 <= index < 0xA000:
            name += f" (axis {(index - 0x6000) // 0x800})"
        return name

    def value(self, index: int, sub: int, raw: bytes) -> str:
        var = self.entry(index, sub)
        code = c.STRUCT_CODES.get(var.data_type) if var is not None else None
        if code is None or struct.calcsize("<" + code) > len(raw):
            if var is not None and var.data_type == c.VISIBLE_STRING:
                return repr(raw.rstrip(b"\0").decode(errors="replace"))
            return raw.hex()
        (value,) = struct.unpack_from("<" + code, raw)
        if isinstance(value, float):
            return f"{value:g}"
        if var.data_type in (c.UNSIGNED8, c.UNSIGNED16, c.UNSIGNED32, c.UNSIGNED64) and (
            "word" in var.name.lower()
            or "register" in var.name.lower()
            or "error code" in var.name.lower()  # CiA 402 0x603F: an EMCY code
            or "COB-ID" in var.name
            or "object" in var.name.lower()
            or index < 0x2000
        ):
            return f"0x{value:0{2 * struct.calcsize('<' + code)}X}"
        return str(value)


class CanopenDecoder:
    """Decode frames of a CANopen bus; ``nodes`` maps node ID -> device kind (EDS stem)."""

    def __init__(self, nodes: dict[int, str] | None = None):
        self.nodes: dict[int, _Node] = {
            nid: _Node(nid, kind) for nid, kind in (nodes or {}).items()
        }
        self._pdo_by_id: dict[int, _Pdo] = {}
        self._pending: dict[int, tuple[int, int, int]] = {}  # node -> (index, sub, value)
        self._transfer: dict[int, tuple[int, int]] = {}  # node -> (index, sub) of the SDO
        self._block: dict[int, bool] = {}  # node -> inside a block download sub-block
        self._rebuild()

    def _node(self, node_id: int) -> _Node:
        node = self.nodes.get(node_id)
        if node is None:
            node = self.nodes[node_id] = _Node(node_id, None)
        return node

    def _rebuild(self) -> None:
        self._pdo_by_id = {
            pdo.cob_id & 0x7FF: pdo
            for node in self.nodes.values()
            for pdo in node.pdos.values()
            if pdo.valid
        }

    # --- state ------------------------------------------------------------------------------
    def observe(self, can_id: int, data: bytes) -> None:
        """Follow SDO traffic (transfers in progress, confirmed PDO remaps); cheap otherwise."""
        if not 0x581 <= can_id <= 0x67F or 0x600 == can_id or len(data) < 1:
            return
        node = self.nodes.get(can_id & 0x7F)
        if node is not None and node.dialect is not None:
            return  # the node's own dialect shares these IDs: no SDO here
        if can_id >= 0x600:
            node_id, b0 = can_id - 0x600, data[0]
            if self._block.get(node_id):
                if b0 & 0x80:
                    self._block[node_id] = False
                return
            ccs = b0 >> 5
            if (
                ccs
                in (
                    c.SdoCcs.INITIATE_DOWNLOAD,
                    c.SdoCcs.INITIATE_UPLOAD,
                    c.SdoCcs.BLOCK_DOWNLOAD,
                    c.SdoCcs.BLOCK_UPLOAD,
                )
                and len(data) >= 4
            ):
                index, sub = struct.unpack_from("<HB", data, 1)
                if not (ccs in (c.SdoCcs.BLOCK_DOWNLOAD, c.SdoCcs.BLOCK_UPLOAD) and b0 & 1):
                    self._transfer[node_id] = (index, sub)
                if ccs == c.SdoCcs.INITIATE_DOWNLOAD and b0 & 0x02 and len(data) >= 8:
                    n = (b0 >> 2) & 3 if b0 & 1 else 0
                    value = int.from_bytes(data[4 : 8 - n], "little")
                    if 0x1400 <= index < 0x1C00:
                        self._pending[node_id] = (index, sub, value)
        else:
            node_id, b0 = can_id - 0x580, data[0]
            scs = b0 >> 5
            if scs == c.SdoScs.INITIATE_DOWNLOAD and len(data) >= 4:
                pending = self._pending.pop(node_id, None)
                if pending is not None and pending[:2] == struct.unpack_from("<HB", data, 1):
                    self._apply(node_id, *pending)
            elif scs == c.SdoScs.ABORT:
                self._pending.pop(node_id, None)
                self._block[node_id] = False
            elif scs == c.SdoScs.BLOCK_DOWNLOAD and b0 & 3 == 0:
                self._block[node_id] = True  # initiate response: sub-block segments follow

    def _apply(self, node_id: int, index: int, sub: int, value: int) -> None:
        node = self._node(node_id)
        if 0x1400 <= index < 0x1600 or 0x1800 <= index < 0x1A00:
            comm = index
        else:
            comm = index - 0x200
        pdo = node.pdos.get(comm)
        if pdo is None:
            number = (comm & 0x1FF) + 1
            kind = "TPDO" if comm >= 0x1800 else "RPDO"
            pdo = node.pdos[comm] = _Pdo(kind, number, node_id, c.COB_ID_INVALID, 0)
        if comm == index:
            if sub == 1:
                pdo.cob_id = value
                self._rebuild()
        elif sub == 0:
            pdo.count = value
        else:
            pdo.entries[sub] = value

    # --- meaning ----------------------------------------------------------------------------
    def decode(
        self, can_id: int, data: bytes, *, remote: bool = False, extended: bool = False
    ) -> str:
        """The meaning of a frame, following state (call for every frame, in order)."""
        text = self.describe(can_id, data, remote=remote, extended=extended)
        self.observe(can_id, data)
        return text

    def describe(
        self, can_id: int, data: bytes, *, remote: bool = False, extended: bool = False
    ) -> str:
        """The meaning of a frame given what the decoder knows now (no state change)."""
        data = bytes(data)
        if extended:
            return "29-bit identifier (not CANopen)"
        text = self._describe(can_id, data)
        return f"RTR {text}" if remote else text

    def _describe(self, can_id: int, data: bytes) -> str:
        node = self.nodes.get(can_id & 0x7F)
        if node is not None and node.dialect is not None and can_id != c.SYNC_ID:
            return node.dialect.describe(can_id, data)
        if can_id == c.NMT_ID:
            if len(data) < 2:
                return "NMT (short frame)"
            name = _enum_name(c.NmtCommand, data[0]) or f"command 0x{data[0]:02X}"
            target = "all nodes" if data[1] == 0 else f"node {data[1]}"
            return f"NMT {name} {target}"
        if can_id == c.GFC_ID:
            return "GFC (global fail-safe command)"
        if can_id == c.SYNC_ID:
            return f"SYNC counter={data[0]}" if data else "SYNC"
        if c.EMCY_BASE < can_id < c.EMCY_BASE + 0x80:
            return self._emcy(can_id - c.EMCY_BASE, data)
        if can_id == c.TIME_ID:
            return "TIME"
        if srdo.COB_ID_MIN <= can_id <= srdo.COB_ID_MAX:
            return self._srdo(can_id, data)
        pdo = self._pdo_by_id.get(can_id)
        if pdo is not None:
            return self._pdo(pdo, data)
        if c.SDO_TX_BASE < can_id < c.SDO_TX_BASE + 0x80:
            return self._sdo(can_id - c.SDO_TX_BASE, data, response=True)
        if c.SDO_RX_BASE < can_id < c.SDO_RX_BASE + 0x80:
            return self._sdo(can_id - c.SDO_RX_BASE, data, response=False)
        if c.HEARTBEAT_BASE < can_id < c.HEARTBEAT_BASE + 0x80:
            node = can_id - c.HEARTBEAT_BASE
            if len(data) != 1:
                return f"heartbeat node {node} (length {len(data)})"
            if data[0] == 0:
                return f"boot-up node {node}"
            state = _enum_name(c.NmtState, data[0] & 0x7F) or f"state 0x{data[0]:02X}"
            return f"heartbeat node {node}: {state}"
        for bases, kind in ((c.TPDO_BASES, "TPDO"), (c.RPDO_BASES, "RPDO")):
            for k, base in enumerate(bases):
                if base < can_id < base + 0x80:
                    return f"{kind}{k + 1} node {can_id - base} (mapping unknown)"
        return "not in the CANopen pre-defined connection set"

    def _srdo(self, can_id: int, data: bytes) -> str:
        """SRDO 1 of a node by its default COB-IDs; the cell's payloads by what the node's
        EDS maps into its SRDO 1 (the PLC's command or a drive's safe speed)."""
        normal = can_id if can_id % 2 else can_id - 1
        node_id = (normal - srdo.DEFAULT_COB_ID_BASE) // 2
        if not normal % 2 or not 1 <= node_id <= srdo.MAX_DEFAULT_NODE_ID:
            return "SRDO"
        if can_id != normal:
            return f"SRDO node {node_id} (inverted copy, {len(data)} bytes)"
        carries = self._node(node_id).srdo1_object
        if carries == safe_motion.SAFETY_COMMAND and len(data) == safe_motion.COMMAND_LENGTH:
            cmd = safe_motion.SafetyCommand.unpack(data)
            limit = (
                "none"
                if cmd.speed_limit_mm_s == safe_motion.NO_LIMIT
                else (f"{cmd.speed_limit_mm_s} mm/s")
            )
            return (
                f"SRDO node {node_id} safety command: M{cmd.mode} stop={cmd.stop.name} "
                f"speed limit {limit}, force limit {cmd.force_limit_n} N"
            )
        if carries == safe_motion.SAFE_SPEED and len(data) == safe_motion.SAFE_SPEED_LENGTH:
            speed = safe_motion.SafeSpeed.unpack(data)
            bits = safe_motion.StateBit(speed.state)
            return (
                f"SRDO node {node_id} safe speed: {speed.speed_mm_s} mm/s, limit in force "
                f"{speed.limit_mm_s}, state {bits.name or '0'}"
            )
        return f"SRDO node {node_id} ({len(data)} bytes)"

    def _emcy(self, node_id: int, data: bytes) -> str:
        if not data:
            return f"EMCY node {node_id} (empty)"
        if len(data) < 3:
            return f"EMCY node {node_id} (short frame)"
        code, register = struct.unpack_from("<HB", data)
        name = (
            _enum_name(c.EmcyCode, code)
            or _enum_name(srdo.SrdoEmcy, code)
            or (_SAFE_MOTION_EMCY.get(code))
        )
        text = (
            f"EMCY node {node_id}: 0x{code:04X}{' ' + name if name else ''}, "
            f"error register 0x{register:02X}"
        )
        if len(data) > 3 and any(data[3:]):
            text += f", manufacturer {data[3:].hex()}"
        return text

    def _pdo(self, pdo: _Pdo, data: bytes) -> str:
        head = f"{pdo.kind}{pdo.number} node {pdo.node}"
        node = self.nodes[pdo.node]
        mapping = pdo.mapping()
        if not mapping:
            return f"{head}: (no mapping) {data.hex()}"
        parts, pos = [], 0
        for index, sub, bits in mapping:
            if bits % 8 or pos + bits // 8 > len(data):
                need = sum(b for _i, _s, b in mapping) // 8
                parts.append(f"... ({len(data)} of {need} bytes)")
                break
            raw = data[pos : pos + bits // 8]
            pos += bits // 8
            if index < 0x1000:  # dummy mapping
                continue
            name = node.name(index, sub) or f"{index:04X}:{sub:02X}"
            parts.append(f"{name}={node.value(index, sub, raw)}")
        return f"{head}: " + ", ".join(parts)

    def _obj(self, node_id: int, index: int, sub: int) -> str:
        name = self._node(node_id).name(index, sub)
        return f"{index:04X}:{sub:02X}" + (f" {name}" if name else "")

    def _sdo(self, node_id: int, data: bytes, response: bool) -> str:
        who = f"SDO {'response from' if response else 'request to'} node {node_id}"
        if len(data) < 1:
            return f"{who}: empty frame"
        b0 = data[0]
        if not response and self._block.get(node_id):
            return f"{who}: block segment {b0 & 0x7F}{' (last)' if b0 & 0x80 else ''}"
        cs = b0 >> 5
        have_index = len(data) >= 4
        index, sub = struct.unpack_from("<HB", data, 1) if have_index else (0, 0)
        obj = self._obj(node_id, index, sub) if have_index else "?"
        node = self._node(node_id)
        if len(data) != 8:
            return f"{who}: {len(data)} bytes (SDO frames have 8)"
        if cs == 4:  # abort, both directions
            (code,) = struct.unpack_from("<I", data, 4)
            name = _enum_name(c.SdoAbort, code) or "unknown abort code"
            return f"{who}: ABORT {obj}: 0x{code:08X} {name}"
        if not response:
            if cs == c.SdoCcs.INITIATE_DOWNLOAD:
                if b0 & 0x02:
                    n = (b0 >> 2) & 3 if b0 & 1 else 0
                    return f"{who}: write {obj} = {node.value(index, sub, data[4 : 8 - n])}"
                size = struct.unpack_from("<I", data, 4)[0] if b0 & 1 else None
                return f"{who}: initiate segmented write {obj}" + (
                    f" ({size} bytes)" if size is not None else ""
                )
            if cs == c.SdoCcs.DOWNLOAD_SEGMENT:
                n = (b0 >> 1) & 7
                return (
                    f"{who}: write segment t={(b0 >> 4) & 1}, {7 - n} bytes"
                    + (" (last)" if b0 & 1 else "")
                    + f" {data[1 : 8 - n].hex()}"
                )
            if cs == c.SdoCcs.INITIATE_UPLOAD:
                return f"{who}: read {obj}"
            if cs == c.SdoCcs.UPLOAD_SEGMENT:
                return f"{who}: read segment t={(b0 >> 4) & 1}"
            if cs == c.SdoCcs.BLOCK_DOWNLOAD:
                sub_cs = b0 & 1
                return f"{who}: block write {'initiate ' + obj if sub_cs == 0 else 'end'}"
            if cs == c.SdoCcs.BLOCK_UPLOAD:
                return f"{who}: block read (cs {b0 & 3}) {obj if b0 & 3 == 0 else ''}".rstrip()
            return f"{who}: invalid command specifier {cs}"
        transfer = self._transfer.get(node_id)
        if cs == c.SdoScs.INITIATE_DOWNLOAD:
            return f"{who}: write {obj} OK"
        if cs == c.SdoScs.DOWNLOAD_SEGMENT:
            return f"{who}: write segment t={(b0 >> 4) & 1} OK"
        if cs == c.SdoScs.INITIATE_UPLOAD:
            if b0 & 0x02:
                n = (b0 >> 2) & 3 if b0 & 1 else 0
                return f"{who}: read {obj} = {node.value(index, sub, data[4 : 8 - n])}"
            size = struct.unpack_from("<I", data, 4)[0] if b0 & 1 else None
            return f"{who}: read {obj}: segmented" + (f", {size} bytes" if size is not None else "")
        if cs == c.SdoScs.UPLOAD_SEGMENT:
            n = (b0 >> 1) & 7
            what = f" of {self._obj(node_id, *transfer)}" if transfer else ""
            return (
                f"{who}: read segment{what} t={(b0 >> 4) & 1}, {7 - n} bytes"
                + (" (last)" if b0 & 1 else "")
                + f" {data[1 : 8 - n].hex()}"
            )
        if cs == c.SdoScs.BLOCK_DOWNLOAD:
            ss = b0 & 3
            return f"{who}: block write " + {
                0: f"initiate {obj} OK, blksize {data[4]}",
                1: "end OK",
                2: f"ack seq {data[1]}, blksize {data[2]}",
            }.get(ss, f"subcommand {ss}")
        if cs == c.SdoScs.BLOCK_UPLOAD:
            return f"{who}: block read (ss {b0 & 3})"
        return f"{who}: invalid command specifier {cs}"


def nodes_from_metadata(text: str | None) -> dict[int, str]:
    """The ``nodes`` entry of a recording's metadata (JSON {"4": "stepper_card"})."""
    import json

    if not text:
        return {}
    return {int(k): v for k, v in json.loads(text).items()}
