"""Control requests at the telemetry boundary: parsed, checked, refused precisely.

Every ``@control`` request is a JSON object; before any callback runs it is
checked here, so a bad request gets an error reply naming the field and the
accepted values and changes nothing:

- numbers must be finite: ``NaN``, ``Infinity``, ``-Infinity`` (which Python's
  JSON reader would accept) and overflowing literals such as ``1e999`` are
  refused, with the field named;
- fields must be known (a misspelt ``"vlaue"`` is an error, not a default);
- ``inject``: the node's device kind must declare the fault, each parameter
  must be one the fault takes, of its type and in its range
  (:data:`LIVE_FAULTS`); the device still checks what only it can know;
- ``input``: the name must be one the host program declares and the value
  in its declared range (``INPUTS`` of the program: a mapping name ->
  ``(low, high)``, or just the names);
- ``step``: 1..1000000 cycles; ``pause``: true or false.

:data:`LIVE_FAULTS` is the one table of faults a running cell accepts over
telemetry, by device kind (``VirtualDevice.kind``); a device kind not in it
takes no live fault.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Iterable, Mapping

from hil.protocols.pd3_daq_od import N_CHANNELS
from hil.protocols.stepper_card_od import N_AXES

MAX_STEP_CYCLES = 1_000_000


class ControlError(ValueError):
    """A control request that names something that does not exist or is malformed."""


class _NonFinite:
    """A JSON number that is not finite (kept as text so the error names its field)."""

    def __init__(self, text: str):
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _parse_float(text: str):
    value = float(text)
    return value if math.isfinite(value) else _NonFinite(text)


def parse_request(payload: bytes | None) -> dict:
    """The request object of a query payload (empty payload: ``{}``)."""
    if not payload:
        return {}
    try:
        request = json.loads(payload, parse_constant=_NonFinite, parse_float=_parse_float)
    except (ValueError, UnicodeDecodeError) as err:
        raise ControlError(f"request payload is not JSON: {err}") from None
    if not isinstance(request, dict):
        raise ControlError("request payload must be a JSON object")
    return request


def _number(value, where: str, accepted: str) -> float:
    """A finite JSON number (not a bool) as float; ControlError names ``where``."""
    if isinstance(value, _NonFinite):
        raise ControlError(f"{where}: {value.text} is not a finite number; accepted: {accepted}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ControlError(f"{where}: {value!r} is not a number; accepted: {accepted}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ControlError(f"{where}: {value!r} is not a finite number; accepted: {accepted}")
    return number


def _only(request: dict, fields: Iterable[str]) -> None:
    unknown = sorted(set(request) - set(fields))
    if unknown:
        raise ControlError(f"unknown field {unknown[0]!r}; accepted: {', '.join(fields)}")


def _field(request: dict, name: str, kind: type, what: str, default=...):
    if name not in request:
        if default is not ...:
            return default
        raise ControlError(f"missing field {name!r} ({what})")
    value = request[name]
    if (
        isinstance(value, _NonFinite)
        or (isinstance(value, bool) and kind is not bool)
        or not isinstance(value, kind)
    ):
        raise ControlError(f"field {name!r}: {value!r} is not {what}")
    return value


# --- live faults -------------------------------------------------------------------------
@dataclass(frozen=True)
class FaultParam:
    """One parameter of a live fault: an integer or number in ``[low, high]``, or one of
    ``choices``; ``required`` when the device has no meaningful default."""

    kind: str  # "int", "number" or "choice"
    low: float | None = None
    high: float | None = None
    choices: tuple = ()
    required: bool = False
    unit: str = ""

    def accepted(self) -> str:
        if self.kind == "choice":
            return "one of " + ", ".join(json.dumps(c) for c in self.choices)
        what = "an integer" if self.kind == "int" else "a finite number"
        if self.low is not None and self.high is not None:
            what += f" in {_fmt(self.low)}..{_fmt(self.high)}"
        elif self.low is not None:
            what += f" >= {_fmt(self.low)}"
        return what + (f" ({self.unit})" if self.unit else "")

    def check(self, where: str, value):
        if self.kind == "choice":
            if (
                isinstance(value, bool)
                or value not in self.choices
                or isinstance(value, _NonFinite)
            ):
                raise ControlError(
                    f"{where}: {value!r} is not accepted; accepted: {self.accepted()}"
                )
            return value
        if self.kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
            raise ControlError(f"{where}: {value!r} is not accepted; accepted: {self.accepted()}")
        number = _number(value, where, self.accepted())
        if (self.low is not None and number < self.low) or (
            self.high is not None and number > self.high
        ):
            raise ControlError(f"{where}: {value!r} is out of range; accepted: {self.accepted()}")
        return value if self.kind == "int" else number


def _fmt(x: float) -> str:
    return f"{x:g}"


_AXIS = FaultParam("int", 0, N_AXES - 1)
_CHANNEL = FaultParam("int", 1, N_CHANNELS, required=True)
_POLARITY = FaultParam("choice", choices=(1, -1))

#: device kind -> fault -> parameter -> FaultParam: what ``@control/inject`` accepts
#: (the devices' ``inject(fault, **params)``; PD3 faults as in devices.plants.pd3_sensor)
LIVE_FAULTS: dict[str, dict[str, dict[str, FaultParam]]] = {
    "stepper_card": {
        "driver_alarm": {"axis": _AXIS},
        "clear_driver_alarm": {"axis": _AXIS},
        "load_torque": {"axis": _AXIS, "torque_nm": FaultParam("number", unit="N*m")},
    },
    "bldc_drive": {"over_current": {}},
    "jr3_bridge": {"disconnect": {}, "reconnect": {}, "freeze": {}},
    "safety_plc": {
        "silence": {},
        "unsilence": {},
        "scan_resume": {},
        "scan_freeze": {"duration_ms": FaultParam("int", 1, unit="ms")},
    },
    "pd3_daq": {
        "clear": {"channel": _CHANNEL},
        "disconnected": {
            "channel": _CHANNEL,
            "reads": FaultParam("choice", choices=("zero", "rail")),
            "polarity": _POLARITY,
        },
        "peeling": {
            "channel": _CHANNEL,
            "gain": FaultParam("number", 0.0, 1.0),
            "drift_mv_per_s": FaultParam("number", unit="mV/s"),
        },
        "stuck": {"channel": _CHANNEL},
        "offset": {
            "channel": _CHANNEL,
            "offset_n": FaultParam("number", unit="N"),
            "offset_mv": FaultParam("number", unit="mV"),
        },
        "noise_burst": {"channel": _CHANNEL, "rms_n": FaultParam("number", 0.0, unit="N")},
        "saturated": {"channel": _CHANNEL, "polarity": _POLARITY},
    },
}


def check_fault(kind: str, node: int, fault: str, params: dict) -> dict:
    """The checked parameters of ``fault`` for a device of ``kind`` (node ``node``)."""
    faults = LIVE_FAULTS.get(kind)
    if not faults:
        raise ControlError(
            f"node {node} ({kind or 'unknown kind'}) takes no live faults; "
            f"device kinds that do: {', '.join(LIVE_FAULTS)}"
        )
    spec = faults.get(fault)
    if spec is None:
        raise ControlError(
            f"field 'fault': node {node} ({kind}) has no live fault {fault!r}; "
            f"accepted: {', '.join(faults)}"
        )
    unknown = sorted(set(params) - set(spec))
    if unknown:
        raise ControlError(
            f"field 'params': fault {fault!r} of {kind} takes no parameter "
            f"{unknown[0]!r}; accepted: "
            f"{', '.join(spec) or 'no parameters'}"
        )
    checked = {}
    for name, param in spec.items():
        if name in params:
            checked[name] = param.check(f"field 'params.{name}'", params[name])
        elif param.required:
            raise ControlError(
                f"field 'params': fault {fault!r} of {kind} needs {name!r} ({param.accepted()})"
            )
    return checked


# --- the requests of each action -----------------------------------------------------------
def parse_inject(request: dict) -> tuple[int, str, dict]:
    _only(request, ("node", "fault", "params"))
    return (
        _field(request, "node", int, "a node ID"),
        _field(request, "fault", str, "a fault name"),
        _field(request, "params", dict, "an object of fault parameters", {}),
    )


def parse_pause(request: dict) -> tuple[bool]:
    _only(request, ("paused",))
    return (_field(request, "paused", bool, "true or false", True),)


def parse_step(request: dict) -> tuple[int]:
    _only(request, ("cycles",))
    cycles = _field(
        request, "cycles", int, f"an integer number of cycles in 1..{MAX_STEP_CYCLES}", 1
    )
    if not 1 <= cycles <= MAX_STEP_CYCLES:
        raise ControlError(f"field 'cycles': {cycles} outside 1..{MAX_STEP_CYCLES}")
    return (cycles,)


def input_parser(inputs: Mapping[str, tuple[float, float]] | Iterable[str] | None):
    """A parser of ``input`` requests for the inputs a host program declares (see the
    module docstring); ``None``: any name, a finite value (the program decides)."""
    if inputs is None:
        ranges: dict[str, tuple[float, float] | None] | None = None
    elif isinstance(inputs, Mapping):
        ranges = {str(name): (float(lo), float(hi)) for name, (lo, hi) in inputs.items()}
    else:
        ranges = {str(name): None for name in inputs}

    def parse(request: dict) -> tuple[str, float]:
        _only(request, ("name", "value"))
        name = _field(request, "name", str, "an input name")
        if ranges is not None and name not in ranges:
            raise ControlError(
                f"field 'name': unknown input {name!r}; accepted: "
                f"{', '.join(ranges) or 'none (the program declares no inputs)'}"
            )
        limits = ranges.get(name) if ranges is not None else None
        accepted = "a finite number" + (
            f" in {_fmt(limits[0])}..{_fmt(limits[1])}" if limits else ""
        )
        if "value" not in request:
            raise ControlError(f"missing field 'value' ({accepted})")
        value = _number(request["value"], "field 'value'", accepted)
        if limits and not limits[0] <= value <= limits[1]:
            raise ControlError(
                f"field 'value': {value:g} is out of range for input {name!r}; accepted: {accepted}"
            )
        return name, value

    return parse
