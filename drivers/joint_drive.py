"""Host driver for the rotary joint drive (CiA 402, cyclic synchronous torque), canopen only.

Configuration by SDO in pre-operational, as a master configures a slave: 0x1006 (the
host loop's cycle, ``drivers.canopen_master``), TPDO 1 = statusword, torque actual
0x6077, position actual 0x6064 and TPDO 2 = velocity actual 0x606C, both on every
SYNC; RPDO 1 = target torque 0x6071, synchronous (taken at the next SYNC); mode 10.
Scalings are read from the device (motor rated torque 0x6076 in mN*m, encoder
resolution 0x608F), so the state and command interfaces are in SI units:
``angle_rad``, ``velocity_rad_s``, ``torque_nm`` (the torque the drive applied),
``limit_active`` (statusword bit 11: the drive clamps the target), ``max_torque_nm``
(0x6072 as read at configuration) and ``command_torque(nm)``.
"""

from __future__ import annotations

import math
import struct

import canopen

from drivers.canopen_master import cyclic_pdos, map_pdo, send_cyclic, set_cycle_period
from drivers.cia402 import Cia402Node
from hil.protocols import cia402 as p
from hil.protocols.cia402 import Statusword as SW
from hil.protocols.eds import load_od

#: 0x608F position encoder resolution (CiA 402)
POSITION_ENCODER_RESOLUTION = 0x608F
_STATE = struct.Struct("<Hhi")
_VELOCITY = struct.Struct("<i")
_COMMAND = struct.Struct("<h")
_LIMIT = int(SW.INTERNAL_LIMIT_ACTIVE)


class JointDriveDriver:
    """One joint drive: enable/disable by SDO, cyclic state and torque by PDO."""

    def __init__(self, network: canopen.Network, node_id: int):
        self.network = network
        self.node_id = node_id
        self._cia402 = Cia402Node(network, node_id, load_od("joint_drive", node_id), n_axes=1)
        self.node = self._cia402.node
        self.axis = self._cia402.axes[0]
        self.statusword = 0
        self._decoded: tuple[int, p.State, bool] | None = None  # (statusword, state, fault)
        self.torque_per_mille = 0
        self.position_counts = 0
        self.velocity_counts_s = 0
        self.rated_torque_nm = 100.0
        self.max_torque_nm = math.inf
        self.rad_per_count = 2 * math.pi / (1 << 24)
        self._state_tpdo = self._velocity_tpdo = None  # their COB-IDs, claimed
        self._cyclic = cyclic_pdos(network)
        self._command_cob: int | None = None

    # --- configuration ----------------------------------------------------------------
    def configure(self, *, cycle_us: int, max_torque_nm: float | None = None) -> list[int]:
        """0x1006, the scalings, the PDOs, mode cst; ``max_torque_nm`` (if given) is
        written to 0x6072. Returns the TPDO COB-IDs to expect after each SYNC."""
        sdo = self.node.sdo
        self.node.nmt.state = "PRE-OPERATIONAL"
        set_cycle_period(self.node, cycle_us)
        self.rated_torque_nm = sdo[p.MOTOR_RATED_TORQUE].raw * 1e-3
        increments = sdo[POSITION_ENCODER_RESOLUTION][1].raw
        revolutions = sdo[POSITION_ENCODER_RESOLUTION][2].raw
        self.rad_per_count = 2 * math.pi * revolutions / increments
        if max_torque_nm is not None:
            sdo[p.MAX_TORQUE].raw = max(1, round(max_torque_nm / self.rated_torque_nm * 1000))
        self.max_torque_nm = sdo[p.MAX_TORQUE].raw * 1e-3 * self.rated_torque_nm
        self.node.tpdo.read()
        self.node.rpdo.read()
        tpdos, rpdos = self.node.tpdo.map, self.node.rpdo.map
        layouts = {
            1: [p.STATUSWORD, p.TORQUE_ACTUAL, p.POSITION_ACTUAL],
            2: [p.VELOCITY_ACTUAL],
        }
        for number, tpdo in tpdos.items():
            map_pdo(tpdo, layouts.get(number, []), 1)
        for number, rpdo in rpdos.items():
            map_pdo(rpdo, [p.TARGET_TORQUE] if number == 1 else [], 1)
        self._state_tpdo = self._cyclic.claim(self.node.network, tpdos[1])
        self._velocity_tpdo = self._cyclic.claim(self.node.network, tpdos[2])
        self._command_cob = rpdos[1].cob_id
        self.axis.set_mode(p.Mode.CYCLIC_SYNC_TORQUE)
        return [tpdos[1].cob_id, tpdos[2].cob_id]

    def start(self) -> None:
        self.node.nmt.state = "OPERATIONAL"

    def enable(self) -> None:
        self.axis.enable()

    def disable(self) -> None:
        self.axis.disable()

    def quick_stop(self) -> None:
        self.axis.quick_stop()

    def cyclic_frame_sizes(self) -> list[int]:
        """Data bytes of this drive's frames per cycle (two TPDOs, one RPDO), for budgets."""
        return [_STATE.size, _VELOCITY.size, _COMMAND.size]

    # --- state interfaces ---------------------------------------------------------------
    def read(self) -> None:
        """Decode this cycle's TPDOs."""
        latest = self._cyclic.latest
        data = latest.get(self._state_tpdo)
        if data is not None and len(data) >= _STATE.size:
            self.statusword, self.torque_per_mille, self.position_counts = _STATE.unpack_from(data)
        data = latest.get(self._velocity_tpdo)
        if data is not None and len(data) >= _VELOCITY.size:
            (self.velocity_counts_s,) = _VELOCITY.unpack_from(data)

    @property
    def angle_rad(self) -> float:
        return self.position_counts * self.rad_per_count

    @property
    def velocity_rad_s(self) -> float:
        return self.velocity_counts_s * self.rad_per_count

    @property
    def torque_nm(self) -> float:
        """The torque the drive applies from this cycle's SYNC on (0x6077, clamped)."""
        return self.torque_per_mille * 1e-3 * self.rated_torque_nm

    @property
    def limit_active(self) -> bool:
        """Statusword bit 11: the drive clamped the target torque this cycle."""
        return bool(self.statusword & _LIMIT)

    def _decode(self) -> tuple[int, p.State, bool]:
        """(statusword, its CiA 402 state, fault), decoded once per new statusword: the
        host asks every cycle, the statusword changes a few times a run."""
        decoded = self._decoded
        statusword = self.statusword
        if decoded is None or decoded[0] != statusword:
            state = p.State.from_statusword(statusword)
            decoded = self._decoded = (statusword, state, state.is_fault)
        return decoded

    @property
    def state(self) -> p.State:
        return self._decode()[1]

    @property
    def fault(self) -> bool:
        return self._decode()[2]

    # --- command interfaces ---------------------------------------------------------------
    def command_torque(self, torque_nm: float) -> None:
        """Target torque 0x6071 (per mille of rated, INTEGER16 range), taken at next SYNC."""
        per_mille = round(torque_nm / self.rated_torque_nm * 1000)
        send_cyclic(
            self.network, self._command_cob, _COMMAND.pack(max(-32768, min(32767, per_mille)))
        )
