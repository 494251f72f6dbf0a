"""Host driver for the PD3 sensor-array DAQ (CiA 404, 9 analogue inputs), over canopen only.

Configuration by SDO in pre-operational: the cycle period 0x1006, the three TPDOs (0x7130:1-9 and
the status summary 0x2150) on every SYNC, the decimal digits 0x6132 read
back so the 16-bit process values become newtons. ``autozero()`` writes the
CiA 404 signature to 0x6125 of every channel; ``set_sensitivity(channel,
mv_per_fs)`` sets the two-point scaling 0x6122 of a channel (commissioning
with the sensor's data sheet). State after each :meth:`read`: ``forces_n``
(9 values, N), ``not_valid`` and ``overloaded`` (9 booleans each, from the
DAQ's own channel diagnosis).
"""

from __future__ import annotations

import struct

import canopen
import numpy as np

from drivers.canopen_master import cyclic_pdos, set_cycle_period
from hil.protocols import pd3_daq_od as od
from hil.protocols.eds import load_od

N = od.N_CHANNELS
_FOUR = struct.Struct("<4h")
_LAST = struct.Struct("<hI")


class Pd3DaqDriver:
    def __init__(self, network: canopen.Network, node_id: int = 16):
        self.node = network.add_node(node_id, load_od("pd3_daq", node_id))
        self.node_id = node_id
        self._raw = [0] * N  # the 16-bit process values of the last TPDOs
        self._scale = [1e-3] * N  # N per unit of them (10^-decimal digits)
        self.status_summary = 0
        self._tpdos: list[int] = []  # COB-IDs of the claimed TPDOs
        self._cyclic = cyclic_pdos(network)

    def configure(self, *, cycle_us: int) -> list[int]:
        """Set the cycle period (0x1006), map the process values and the status summary
        into three synchronous TPDOs."""
        self.node.nmt.state = "PRE-OPERATIONAL"
        set_cycle_period(self.node, cycle_us)
        sdo = self.node.sdo
        self._scale = [10.0 ** -sdo[od.AI_DECIMAL_DIGITS_PV][n].raw for n in range(1, N + 1)]
        self.node.tpdo.read()
        groups = [
            [(od.AI_INPUT_PV_INT16, n) for n in range(1, 5)],
            [(od.AI_INPUT_PV_INT16, n) for n in range(5, 9)],
            [(od.AI_INPUT_PV_INT16, 9), (od.AI_STATUS_SUMMARY, None)],
        ]
        self._tpdos = []
        for number, tpdo in self.node.tpdo.map.items():
            tpdo.clear()
            group = groups[number - 1] if number <= len(groups) else []
            for index, sub in group:
                tpdo.add_variable(index, sub) if sub is not None else tpdo.add_variable(index)
            tpdo.trans_type = 1
            tpdo.enabled = bool(group)
            tpdo.save()
            if group:
                self._tpdos.append(self._cyclic.claim(self.node.network, tpdo))
        return list(self._tpdos)

    def start(self) -> None:
        self.node.nmt.state = "OPERATIONAL"

    def autozero(self) -> None:
        for n in range(1, N + 1):
            self.node.sdo[od.AI_AUTOZERO][n].raw = od.AUTOZERO_SIGNATURE

    def set_sensitivity(self, channel: int, mv_per_fs: float) -> None:
        self.node.sdo[od.AI_SCALING_2_FV][channel + 1].raw = float(mv_per_fs)

    def read(self) -> None:
        latest = self._cyclic.latest
        cob_first, cob_second, cob_third = self._tpdos
        raw = self._raw
        first, second, third = latest.get(cob_first), latest.get(cob_second), latest.get(cob_third)
        if first is not None and len(first) >= 8:
            raw[0:4] = _FOUR.unpack_from(first)
        if second is not None and len(second) >= 8:
            raw[4:8] = _FOUR.unpack_from(second)
        if third is not None and len(third) >= 6:
            raw[8], self.status_summary = _LAST.unpack_from(third)

    @property
    def raw(self) -> np.ndarray:
        """The nine 16-bit process values (0x7130) of the last TPDOs."""
        return np.array(self._raw)

    @property
    def scale(self) -> np.ndarray:
        """N per unit of :attr:`raw`, per channel (10^-decimal digits, 0x6132)."""
        return np.array(self._scale)

    @property
    def forces_n(self) -> np.ndarray:
        return np.array(self.forces_list())

    def forces_list(self) -> list[float]:
        """:attr:`forces_n` as a list of floats (per cycle: no array)."""
        return [value * scale for value, scale in zip(self._raw, self._scale)]

    @property
    def not_valid(self) -> np.ndarray:
        return np.array([bool(self.status_summary >> n & 1) for n in range(N)])

    @property
    def overloaded(self) -> np.ndarray:
        return np.array([bool(self.status_summary >> (16 + n) & 1) for n in range(N)])

    def cyclic_frame_sizes(self) -> list[int]:
        return [8, 8, 6] if self._tpdos else []
