"""Host driver for CiA 402 axes (single- or multi-axis nodes), over canopen only.

Works unchanged on a real CiA 402 device: configuration and commands go by SDO
(state machine via the controlword, profile parameters, set-points with the
CiA 402 handshake), cyclic state comes in TPDOs the driver maps itself, as a
master configuring a slave in pre-operational does. Nothing here knows about
the virtual device.

State interfaces per axis after each :meth:`Cia402Node.read`: ``statusword``,
``position`` (0x6064), ``state`` (CiA 402 state), ``target_reached``,
``fault``. Velocity objects are in the device's units (the stepper card's:
0.1 step/s, see its EDS).
"""

from __future__ import annotations

import struct
from typing import Callable

import canopen

from drivers.canopen_master import cyclic_pdos, set_cycle_period
from hil.protocols import cia402 as p
from hil.protocols import od_cache
from hil.protocols.cia402 import Controlword as CW
from hil.protocols.cia402 import Mode, State
from hil.protocols.cia402 import Statusword as SW

_TARGET_REACHED = int(SW.TARGET_REACHED)  # a plain int: `int & IntFlag` runs Python code

ENABLE_SEQUENCE = {
    State.SWITCH_ON_DISABLED: p.Command.SHUTDOWN,
    State.READY_TO_SWITCH_ON: p.Command.SWITCH_ON,
    State.SWITCHED_ON: p.Command.ENABLE_OPERATION,
    State.QUICK_STOP_ACTIVE: p.Command.DISABLE_VOLTAGE,
}


class Cia402Error(RuntimeError):
    """The device did not do what the CiA 402 protocol asked of it."""


class Cia402Axis:
    """One axis: SDO commands and the cyclic state the node's TPDOs bring."""

    def __init__(self, node: canopen.RemoteNode, axis: int):
        self.node = node
        self.axis = axis
        self.statusword = 0
        self.position = 0
        self.controlword = 0

    def ix(self, index: int) -> int:
        return p.axis_index(index, self.axis)

    # --- state ------------------------------------------------------------------
    @property
    def state(self) -> State:
        return State.from_statusword(self.statusword)

    @property
    def target_reached(self) -> bool:
        return bool(self.statusword & _TARGET_REACHED)

    @property
    def fault(self) -> bool:
        return self.state.is_fault

    def read_statusword(self) -> int:
        self.statusword = self._obj(p.STATUSWORD).raw
        return self.statusword

    def _obj(self, index: int, sub: int | None = None):
        entry = self.node.sdo[self.ix(index)]
        return entry if sub is None else entry[sub]

    def _controlword(self, value: int) -> None:
        self.controlword = value
        self._obj(p.CONTROLWORD).raw = value

    # --- state machine ------------------------------------------------------------
    def enable(self, max_steps: int = 6) -> None:
        """Walk the state machine to operation enabled (fault reset first if needed)."""
        for _ in range(max_steps):
            state = State.from_statusword(self.read_statusword())
            if state is State.OPERATION_ENABLED:
                return
            if state.is_fault:
                self.fault_reset()
                continue
            self._controlword(int(ENABLE_SEQUENCE.get(state, p.Command.SHUTDOWN)))
        raise Cia402Error(f"axis {self.axis}: not enabled, state {self.state.name}")

    def disable(self) -> None:
        self._controlword(int(p.Command.SHUTDOWN))

    def quick_stop(self) -> None:
        self._controlword(int(p.Command.QUICK_STOP))

    def fault_reset(self) -> None:
        """Rising edge of controlword bit 7."""
        self._controlword(0)
        self._controlword(int(p.Command.FAULT_RESET))
        self._controlword(0)
        if State.from_statusword(self.read_statusword()) is State.FAULT:
            raise Cia402Error(
                f"axis {self.axis}: fault persists after reset "
                f"(error code 0x{self._obj(p.ERROR_CODE).raw:04X})"
            )

    def set_mode(self, mode: Mode) -> None:
        self._obj(p.MODES_OF_OPERATION).raw = int(mode)
        display = self._obj(p.MODES_DISPLAY).raw
        if display != int(mode):
            raise Cia402Error(f"axis {self.axis}: mode display {display} after setting {mode}")

    def halt(self, on: bool = True) -> None:
        cw = (self.controlword | CW.HALT) if on else (self.controlword & ~CW.HALT)
        self._controlword(int(cw))

    # --- profiles -------------------------------------------------------------------
    def configure_profile(
        self,
        *,
        velocity: int,
        acceleration: int,
        deceleration: int,
        s_curve: bool = False,
        jerk: int | None = None,
    ) -> None:
        """Profile velocity/acceleration/deceleration (device units), T or S ramp."""
        self._obj(p.PROFILE_VELOCITY).raw = velocity
        self._obj(p.PROFILE_ACCELERATION).raw = acceleration
        self._obj(p.PROFILE_DECELERATION).raw = deceleration
        self._obj(p.MOTION_PROFILE_TYPE).raw = 3 if s_curve else 0
        if jerk is not None:
            self._obj(p.PROFILE_JERK, 1).raw = jerk

    def move_to(self, target: int, *, relative: bool = False, immediate: bool = True) -> None:
        """Profile position set-point with the bit 4 / bit 12 handshake."""
        self._obj(p.TARGET_POSITION).raw = int(target)
        base = int(p.Command.ENABLE_OPERATION) | (self.controlword & CW.HALT)
        flags = (CW.CHANGE_SET_IMMEDIATELY if immediate else 0) | (CW.RELATIVE if relative else 0)
        self._controlword(base | flags | CW.NEW_SET_POINT)
        if not self.read_statusword() & SW.SET_POINT_ACKNOWLEDGE:
            raise Cia402Error(f"axis {self.axis}: set-point not acknowledged")
        self._controlword(base | flags)

    def change_speed(self, velocity: int) -> None:
        """On-the-fly speed change: new profile velocity, same target, change immediately."""
        self._obj(p.PROFILE_VELOCITY).raw = velocity
        self.move_to(self._obj(p.TARGET_POSITION).raw, immediate=True)

    def home_here(self, offset: int = 0, method: int = 37) -> None:
        """Homing on the current position (method 35/37): position actual := offset."""
        self.set_mode(Mode.HOMING)
        self._obj(p.HOMING_METHOD).raw = method
        self._obj(p.HOME_OFFSET).raw = offset
        self._controlword(int(p.Command.ENABLE_OPERATION) | CW.NEW_SET_POINT)
        if not self.read_statusword() & SW.SET_POINT_ACKNOWLEDGE:
            raise Cia402Error(f"axis {self.axis}: homing not attained")
        self._controlword(int(p.Command.ENABLE_OPERATION))


class Cia402Node:
    """A CiA 402 node with ``n_axes`` axes and its cyclic state TPDOs."""

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        eds: str | canopen.ObjectDictionary,
        n_axes: int,
    ):
        """``eds``: the node's dictionary, or the path of its EDS/DCF file (parsed once
        per process, see hil.protocols.od_cache)."""
        if not isinstance(eds, canopen.ObjectDictionary):
            eds = od_cache.import_od(eds, node_id)
        self.node = network.add_node(node_id, eds)
        self.node_id = node_id
        self.axes = [Cia402Axis(self.node, n) for n in range(n_axes)]
        #: (COB-ID, codec, [(axis, attribute name)]) of each claimed state TPDO
        self._tpdo_layout: list[tuple[int, struct.Struct, list]] = []
        #: per claimed TPDO: (COB-ID, its length, its unpack_from, the setter of its fields)
        self._decoders: list[tuple[int, int, Callable, Callable]] = []
        self._cyclic = cyclic_pdos(network)

    def configure_cyclic_state(self, *, cycle_us: int) -> list[int]:
        """Set the cycle period (0x1006), map statuswords and positions into synchronous
        TPDOs (every SYNC).

        Done in pre-operational by SDO (CiA 301 remap procedure, canopen's
        ``PdoMap.save``); returns the TPDO COB-IDs to expect after each SYNC.
        """
        self.node.nmt.state = "PRE-OPERATIONAL"
        set_cycle_period(self.node, cycle_us)
        self.node.tpdo.read()
        groups = [[(p.STATUSWORD, 16, "statusword", a) for a in range(len(self.axes))]]
        positions = [(p.POSITION_ACTUAL, 32, "position", a) for a in range(len(self.axes))]
        groups += [positions[i : i + 2] for i in range(0, len(positions), 2)]
        self._tpdo_layout = []
        for number, tpdo in self.node.tpdo.map.items():
            if number > len(groups):
                tpdo.enabled = False
                tpdo.save()
                continue
            group = groups[number - 1]
            tpdo.clear()
            for index, _bits, _name, axis in group:
                tpdo.add_variable(p.axis_index(index, axis))
            tpdo.trans_type = 1
            tpdo.enabled = True
            tpdo.save()
            codec = struct.Struct(
                "<" + "".join("H" if bits == 16 else "i" for _i, bits, _n, _a in group)
            )
            cob_id = self._cyclic.claim(self.node.network, tpdo)
            fields = [(self.axes[axis], name) for _i, _b, name, axis in group]
            self._tpdo_layout.append((cob_id, codec, fields))
        self._decoders = [
            (cob_id, codec.size, codec.unpack_from, field_setter(fields))
            for cob_id, codec, fields in self._tpdo_layout
        ]
        return [cob_id for cob_id, _c, _f in self._tpdo_layout]

    def start(self) -> None:
        self.node.nmt.state = "OPERATIONAL"

    def cyclic_frame_sizes(self) -> list[int]:
        """Data bytes of the TPDOs ``configure_cyclic_state`` put on every SYNC (bus budgets)."""
        return [codec.size for _tpdo, codec, _fields in self._tpdo_layout]

    def read(self) -> None:
        """Decode the latest TPDOs into the axes' state interfaces."""
        latest = self._cyclic.latest
        for cob_id, size, unpack_from, set_fields in self._decoders:
            data = latest.get(cob_id)
            if data is None or len(data) < size:
                continue
            set_fields(*unpack_from(data))


def field_setter(fields: list[tuple[object, str]]) -> Callable:
    """``set(v0, v1, ...)`` doing ``fields[i][0].<fields[i][1]> = vi`` in order: one
    TPDO's decoded values into their state interfaces, compiled once per mapping (as
    ``dataclasses`` compiles its ``__init__``) instead of a ``setattr`` per value per cycle."""
    for _target, name in fields:
        if not name.isidentifier():
            raise ValueError(f"not an attribute name: {name!r}")
    namespace = {f"t{i}": target for i, (target, _name) in enumerate(fields)}
    args = ", ".join(f"v{i}" for i in range(len(fields)))
    body = "".join(f"    t{i}.{name} = v{i}\n" for i, (_t, name) in enumerate(fields))
    source = f"def set_fields({args}):\n{body or '    pass'}\n"
    where = ", ".join(name for _t, name in fields)
    exec(compile(source, f"<field setter: {where}>", "exec"), namespace)  # noqa: S102
    return namespace["set_fields"]
