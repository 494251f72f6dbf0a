"""Reading cell and scenario TOML files with precise errors.

A bad file fails before anything starts, with a :class:`ConfigError` that names
the file, the key (dotted path) and what is accepted; the CLI turns it into
exit code 2. A schema maps key -> :class:`hil.params.Param` (type, default,
range, unit, ...) or the short form ``(type, default)``; a default of
``REQUIRED`` makes the key mandatory. Numbers must be finite everywhere (TOML
allows ``nan`` and ``inf``) unless a key's ``Param`` says ``finite=False``.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

from hil.params import REQUIRED, Param, ParamError, check_params, shown

__all__ = [
    "REQUIRED",
    "ConfigError",
    "Param",
    "check_choice",
    "check_output_dir",
    "check_output_file",
    "check_range",
    "check_table",
    "check_value",
    "flag_error",
    "load_toml",
    "param",
]


class ConfigError(ValueError):
    """``file: key: problem``. A whole-file problem has no key (None; ``"-"`` is read the
    same) and a command-line flag no file (None, or the flag itself as ``file``): what is
    missing is left out of the message, never printed as ``-:`` or twice."""

    def __init__(self, file: str | Path | None, key: str | None, problem: str):
        shown_key = None if key == "-" else key
        shown_file = None if file is not None and str(file) == shown_key else file
        super().__init__(": ".join(str(p) for p in (shown_file, shown_key, problem) if p))
        self.file, self.key, self.problem = str(file or ""), key or "", problem


def flag_error(flag: str, problem: str) -> ConfigError:
    """A bad command-line flag: ``--flag: problem``."""
    return ConfigError(None, flag, problem)


def load_toml(path: str | Path) -> dict:
    """Parse a TOML file; a missing, unreadable, non-UTF-8 or malformed file is a ConfigError."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(path, None, "is a directory, expected a TOML file")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(path, None, "file not found") from None
    except OSError as err:
        raise ConfigError(path, None, f"cannot read: {err.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(
            path,
            None,
            f"not UTF-8 text: byte 0x{raw[err.start]:02X} at "
            f"offset {err.start} (TOML files are UTF-8)",
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(path, None, f"not valid TOML: {err}") from None


def param(entry) -> Param:
    """A schema entry as a Param (the short form ``(type, default)`` too)."""
    return entry if isinstance(entry, Param) else Param(entry[0], entry[1])


def check_table(file, where: str, table: Any, schema: dict) -> dict:
    """Validate one table against a schema; returns it with defaults filled in."""
    if not isinstance(table, dict):
        raise ConfigError(file, where or None, "must be a table")
    try:
        return check_params({k: param(e) for k, e in schema.items()}, table, where)
    except ParamError as err:
        raise ConfigError(file, err.key, err.problem) from None


def check_value(file, path: str, value, entry) -> Any:
    """One value against one schema entry (a Param or ``(type, default)``)."""
    try:
        return param(entry).check(value, path)
    except ParamError as err:
        raise ConfigError(file, err.key, err.problem) from None


def check_range(file, path: str, value, low=None, high=None) -> None:
    if value != value or (low is not None and value < low) or (high is not None and value > high):
        accepted = (
            f"{low}..{high}"
            if low is not None and high is not None
            else f">= {low}"
            if low is not None
            else f"<= {high}"
        )
        raise ConfigError(file, path, f"expected {accepted}, got {value}")


def check_choice(file, path: str, value, accepted) -> None:
    if value not in accepted:
        raise ConfigError(
            file,
            path,
            f"{shown(value)} not accepted; accepted values: {', '.join(map(str, accepted))}",
        )


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_output_dir(flag: str, path: str | Path) -> None:
    """``path`` is (or can be made) a writable directory; checked before a run, creates
    nothing."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise flag_error(flag, f"{path} exists and is not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise flag_error(flag, f"directory {path} is not writable")
        return
    base = _nearest_existing(path.absolute().parent)
    if not base.is_dir():
        raise flag_error(flag, f"cannot create directory {path}: {base} is not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise flag_error(flag, f"cannot create directory {path}: {base} is not writable")


def check_output_file(flag: str, path: str | Path, what: str = "file") -> None:
    """``path`` can be written (an existing writable file, or a new one in an existing
    writable directory); checked before a run, creates nothing."""
    path = Path(path)
    if path.is_dir():
        raise flag_error(flag, f"cannot write the {what} {path}: is a directory")
    if path.exists():
        if not os.access(path, os.W_OK):
            raise flag_error(flag, f"cannot write the {what} {path}: not writable")
        return
    parent = path.absolute().parent
    if not parent.is_dir():
        base = _nearest_existing(parent)
        problem = "does not exist" if base.is_dir() else f"{base} is not a directory"
        raise flag_error(flag, f"cannot write the {what} {path}: directory {parent} {problem}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise flag_error(
            flag, f"cannot write the {what} {path}: directory {parent} is not writable"
        )
