"""Parameter schemas: one entry per parameter, read by config files and constructors alike.

A :class:`Param` says what a parameter accepts (type, range, unit, choices, list
items and length) and its default. The same schema validates a cell file's
``[[device]]`` table (``hil.config.check_table``, which adds the file name) and
a device constructor's keyword arguments (:func:`check_params`), so a bad value
gets the same answer either way: a :class:`ParamError` (a ``ValueError``)
naming the parameter and what is accepted. Numbers are finite unless an entry
says ``finite=False``. Pure: imports nothing of ours, so devices may use it.
"""

from __future__ import annotations

import copy
import math
import numbers
from collections.abc import Iterator, MutableMapping
from dataclasses import dataclass
from importlib import import_module
from typing import Any

REQUIRED: Any = type("Required", (), {"__repr__": lambda self: "REQUIRED"})()

_NAMES = {
    int: "integer",
    float: "number",
    str: "string",
    bool: "boolean",
    list: "array",
    dict: "table",
}


class ParamError(ValueError):
    """A value a schema does not accept; ``key`` is the parameter (dotted/indexed path)."""

    def __init__(self, key: str, problem: str):
        super().__init__(f"{key}: {problem}")
        self.key, self.problem = key, problem


def _num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def shown(value: Any) -> str:
    """A value as the file wrote it (TOML spelling), not as Python's repr."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)  # 2.0 stays 2.0: "expected an integer, got 2.0"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(shown(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {shown(v)}" for k, v in value.items()) + "}"
    if hasattr(value, "isoformat"):
        return value.isoformat()
    return str(value)


@dataclass(frozen=True)
class Param:
    """What one parameter accepts. ``low``/``high`` are inclusive bounds (``low_open``:
    ``value > low``); ``step``: the value is a whole multiple of it; ``item`` (arrays):
    each element's schema; ``length``: exact length or ``(min, max)``."""

    type: type | tuple
    default: Any = REQUIRED
    low: float | None = None
    high: float | None = None
    unit: str = ""
    doc: str = ""
    finite: bool = True
    choices: tuple | None = None
    item: Param | None = None
    length: int | tuple[int, int] | None = None
    low_open: bool = False
    step: float | None = None

    @property
    def types(self) -> tuple:
        return self.type if isinstance(self.type, tuple) else (self.type,)

    def accepted(self) -> str:
        """What the parameter accepts, in words: the message's 'accepted values' part."""
        if self.choices is not None:
            return "one of " + ", ".join(map(str, self.choices))
        kinds = " or ".join(_NAMES.get(t, t.__name__) for t in self.types)
        if list in self.types:
            n = self.length
            count = (
                ""
                if n is None
                else f"{n} "
                if isinstance(n, int)
                else f"{n[0]}..{n[1]} "
                if n[0]
                else f"up to {n[1]} "
            )
            what = f"an array of {count}"
            return what + (f"({self.item.accepted()})" if self.item else "values").lstrip()
        text = f"{'an' if kinds[0] in 'aeiou' else 'a'} {kinds}"
        if self.low is not None and self.high is not None and not self.low_open:
            text += f" {_num(self.low)}..{_num(self.high)}"
        else:
            if self.low is not None:
                text += f" {'>' if self.low_open else '>='} {_num(self.low)}"
            if self.high is not None:
                text += f"{',' if self.low is not None else ''} <= {_num(self.high)}"
        if self.step is not None:
            text += f" in steps of {_num(self.step)}"
        if self.unit:
            text += f" ({self.unit})"
        if not self.finite:
            text += ", inf allowed"
        return text

    def check(self, value: Any, key: str) -> Any:
        """``value`` as accepted (integers given for numbers become floats), else ParamError."""
        if value is None and self.default is None:
            return None  # an optional key left unset
        kinds = self.types
        if isinstance(value, bool) and bool not in kinds:
            ok = False
        elif int in kinds and isinstance(value, numbers.Integral):
            value, ok = int(value), True  # numpy integers from Python callers too
        elif float in kinds and isinstance(value, numbers.Real):
            value, ok = float(value), True
        elif list in kinds and isinstance(value, tuple):
            ok = True
        else:
            ok = isinstance(value, kinds)
        if not ok:
            raise ParamError(key, f"expected {self.accepted()}, got {shown(value)}")
        if isinstance(value, float) and self.finite and not math.isfinite(value):
            raise ParamError(key, f"expected {self.accepted()}, got {shown(value)}")
        if isinstance(value, (list, tuple)):
            return self._check_list(value, key)
        if isinstance(value, dict):
            _check_finite(value, key)
            return value
        if self.choices is not None and value not in self.choices:
            raise ParamError(
                key,
                f"{shown(value)} not accepted; accepted values: "
                f"{', '.join(map(str, self.choices))}",
            )
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            low_bad = self.low is not None and (
                value <= self.low if self.low_open else value < self.low
            )
            high_bad = self.high is not None and value > self.high
            off_step = self.step is not None and abs(
                round(value / self.step) * self.step - value
            ) > 1e-9 * max(1.0, abs(value))
            if low_bad or high_bad or off_step:
                raise ParamError(key, f"expected {self.accepted()}, got {_num(value)}")
        return value

    def _check_list(self, value, key: str) -> list:
        n = self.length
        if n is not None:
            low, high = (n, n) if isinstance(n, int) else n
            if not low <= len(value) <= high:
                raise ParamError(key, f"expected {self.accepted()}, got {shown(value)}")
        if self.item is None:
            _check_finite(value, key)
            return list(value)
        return [self.item.check(v, f"{key}[{i}]") for i, v in enumerate(value)]


def _check_finite(value, key: str) -> None:
    """NaN or infinity anywhere inside an array or table without an item schema."""
    items = value.items() if isinstance(value, dict) else enumerate(value)
    for k, v in items:
        where = f"{key}.{k}" if isinstance(value, dict) else f"{key}[{k}]"
        if isinstance(v, float) and not math.isfinite(v):
            raise ParamError(where, f"expected a finite number, got {shown(v)}")
        if isinstance(v, (list, tuple, dict)):
            _check_finite(v, where)


def check_params(schema: dict[str, Param], values: dict, where: str = "") -> dict:
    """Validate keyword arguments against a schema; returns them with defaults filled in.

    Unknown or missing keys and bad values raise :class:`ParamError` naming the key."""
    unknown = sorted(set(values) - set(schema))
    if unknown:
        raise ParamError(
            f"{where}.{unknown[0]}" if where else unknown[0],
            f"unknown key; accepted keys: {', '.join(sorted(schema))}",
        )
    out = {}
    for key, param in schema.items():
        path = f"{where}.{key}" if where else key
        if key not in values:
            if param.default is REQUIRED:
                raise ParamError(path, "missing (required)")
            out[key] = copy.deepcopy(param.default)
        else:
            out[key] = param.check(values[key], path)
    return out


#: every random seed (scenario, world, device, ``--seed``): what numpy's SeedSequence takes,
#: bounded to 32 bits so recordings and metadata carry it as a plain JSON integer
SEED = Param(int, 0, 0, 2**32 - 1, doc="random seed")


def node_id(default: Any = REQUIRED, doc: str = "CANopen node ID") -> Param:
    """A node ID on the bus: 1..127 (CiA 301)."""
    return Param(int, default, 1, 127, doc=doc)


def defaults(schema: dict[str, Param]) -> dict:
    """The schema's defaults (required keys left out)."""
    return {k: p.default for k, p in schema.items() if p.default is not REQUIRED}


def registry(*classes: type) -> dict[str, type]:
    """``{cls.kind: cls}`` for the classes of one family (device kinds, worlds, host
    programs): each class names itself (``kind``), declares its parameters once
    (``PARAMS``, a schema of :class:`Param`) and validates its own table (``parse``), so
    adding one is writing the class and listing it here. Two classes of one kind are a
    programming error, caught at import."""
    found: dict[str, type] = {}
    for cls in classes:
        kind = getattr(cls, "kind", None)
        if not isinstance(kind, str) or not kind:
            raise TypeError(f"{cls.__qualname__} has no kind name")
        if kind in found:
            raise TypeError(
                f"kind {kind!r} registered twice: {found[kind].__qualname__} and {cls.__qualname__}"
            )
        found[kind] = cls
    return found


class LazyRegistry(MutableMapping):
    """``{kind: class}`` like :func:`registry`, but each class is imported the first time
    it is looked up: a cell names one world (the default cell none) and a scenario one
    host program, and importing every world with its plants cost ``hil up`` a tenth of
    its start-up, every program with its drivers and controllers cost each ``hil run``
    about a fifth of its set-up (the tree has no bytecode cache). The kinds are listed
    with the module and class that define them; a class whose own ``kind`` differs is an
    error when it loads."""

    def __init__(self, where: dict[str, str]):
        self._where = dict(where)  # kind -> "module:Class"
        self._loaded: dict[str, type] = {}

    def __getitem__(self, kind: str) -> type:
        cls = self._loaded.get(kind)
        if cls is None:
            module, _, name = self._where[kind].partition(":")
            cls = getattr(import_module(module), name)
            if getattr(cls, "kind", None) != kind:
                raise TypeError(
                    f"{self._where[kind]} is listed as {kind!r} but its kind is "
                    f"{getattr(cls, 'kind', None)!r}"
                )
            self._loaded[kind] = cls
        return cls

    def __setitem__(self, kind: str, cls: type) -> None:
        self._where[kind] = f"{cls.__module__}:{cls.__qualname__}"
        self._loaded[kind] = cls

    def __delitem__(self, kind: str) -> None:
        del self._where[kind]
        self._loaded.pop(kind, None)

    def __iter__(self) -> Iterator[str]:
        return iter(self._where)

    def __len__(self) -> int:
        return len(self._where)

    def __contains__(self, kind: object) -> bool:
        return kind in self._where
