"""Reading cell and scenario TOML files with precise errors.

A bad file fails before anything starts, with a :class:`ConfigError` that names
the file, the key (dotted path) and what is accepted; the CLI turns it into
exit code 2. Schemas are plain dicts: key -> (type or tuple of types, default)
where a default of ``REQUIRED`` makes the key mandatory.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

REQUIRED = object()


class ConfigError(ValueError):
    def __init__(self, file: str | Path, key: str, problem: str):
        super().__init__(f"{file}: {key}: {problem}")
        self.file, self.key, self.problem = str(file), key, problem


def load_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(path, "-", "file not found") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(path, "-", f"not valid TOML: {err}") from None


def _type_name(t) -> str:
    names = {int: "integer", float: "number", str: "string", bool: "boolean", list: "array",
             dict: "table"}
    if isinstance(t, tuple):
        return " or ".join(names.get(x, x.__name__) for x in t)
    return names.get(t, t.__name__)


def check_table(file, where: str, table: Any, schema: dict[str, tuple]) -> dict:
    """Validate one table against a schema; returns it with defaults filled in."""
    if not isinstance(table, dict):
        raise ConfigError(file, where or "-", "must be a table")
    unknown = sorted(set(table) - set(schema))
    if unknown:
        key = f"{where}.{unknown[0]}" if where else unknown[0]
        raise ConfigError(file, key, f"unknown key; accepted keys: {', '.join(sorted(schema))}")
    out = {}
    for key, (kind, default) in schema.items():
        path = f"{where}.{key}" if where else key
        if key not in table:
            if default is REQUIRED:
                raise ConfigError(file, path, "missing (required)")
            out[key] = default
            continue
        value = table[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            ok, value = True, float(value)
        if not ok:
            raise ConfigError(file, path, f"expected {_type_name(kind)}, got {value!r}")
        out[key] = value
    return out


def check_range(file, path: str, value, low=None, high=None) -> None:
    if (low is not None and value < low) or (high is not None and value > high):
        raise ConfigError(file, path, f"{value} outside {low}..{high}")


def check_choice(file, path: str, value, accepted) -> None:
    if value not in accepted:
        raise ConfigError(file, path, f"{value!r} not accepted; accepted values: "
                                      f"{', '.join(map(str, accepted))}")
