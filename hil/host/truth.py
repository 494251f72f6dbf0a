"""The physical truth of a run as the host's metrics read it: a recorded stream, not a world.

A world (``hil.worlds``) says what is physically true at device time ``t`` through
``World.truth(now_us) -> {name: float}`` (flat names, arrays as ``name.0``,
``name.1``...). The run records that stream (one row per host cycle, taken after the
device side's step of that cycle; the MCAP recording carries it too), and a host
program's metrics read it after the run as columns. A host program never holds a world
or plant object, so the same program runs against a remote daemon or real hardware, where
the truth is simply absent (``TruthLog.empty``) and the truth-based metrics are left out.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np


class TruthLog:
    """Rows of ``(t_s, {name: value})`` appended during a run; columns by name after it.

    A name missing from a row reads NaN there (a world may add names as it goes)."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._rows: list[Mapping[str, float]] = []

    def append(self, t_s: float, values: Mapping[str, float]) -> None:
        self._t.append(float(t_s))
        self._rows.append(dict(values))

    @property
    def empty(self) -> bool:
        return not self._rows

    def __len__(self) -> int:
        return len(self._rows)

    @property
    def t_s(self) -> np.ndarray:
        return np.asarray(self._t, dtype=float)

    def names(self) -> list[str]:
        seen: dict[str, None] = {}
        for row in self._rows:
            seen.update(dict.fromkeys(row))
        return list(seen)

    def column(self, name: str) -> np.ndarray:
        """One name's values, one per row (NaN where a row lacks it); KeyError if no row
        has it (a misspelt name is a bug, not missing data)."""
        if self._rows and not any(name in row for row in self._rows):
            raise KeyError(f"no truth named {name!r}; recorded: {', '.join(self.names())}")
        return np.asarray([row.get(name, math.nan) for row in self._rows], dtype=float)

    def vector(self, name: str, size: int) -> np.ndarray:
        """``name.0`` .. ``name.<size-1>`` as an (rows, size) array."""
        return (
            np.column_stack([self.column(f"{name}.{i}") for i in range(size)])
            if (self._rows)
            else np.zeros((0, size))
        )

    def vector_at(self, name: str, size: int, t_s) -> np.ndarray:
        """``name.0`` .. ``name.<size-1>`` in the last row at or before ``t_s`` (the first
        row before the first): a ``size`` vector for one time, ``(len(t_s), size)`` for
        an array of times (a host program's cycle times, say)."""
        rows = (
            np.searchsorted(self.t_s, np.atleast_1d(np.asarray(t_s, dtype=float)), side="right") - 1
        )
        values = self.vector(name, size)[np.maximum(rows, 0)]
        return values[0] if np.ndim(t_s) == 0 else values

    def at(self, t_s: float) -> dict[str, float]:
        """The last row at or before ``t_s`` (the first row before the first)."""
        if not self._rows:
            return {}
        i = int(np.searchsorted(self.t_s, t_s, side="right")) - 1
        return dict(self._rows[max(i, 0)])


def crossings(t_s: np.ndarray, values: np.ndarray, level: float) -> list[tuple[float, str]]:
    """Times a sampled signal crosses ``level`` (linear between samples): "in" when it goes
    below it, "out" when it leaves; a signal dwelling on the level crosses where it leaves."""
    found: list[tuple[float, str]] = []
    side = 0  # the side of the level last seen strictly off it (0: none yet)
    previous: tuple[float, float] | None = None
    for t, v in zip(t_s.tolist(), values.tolist()):
        s = (v > level) - (v < level)
        if s and side and s != side:
            t0, v0 = previous
            crossing = t0 if v0 == level else t0 + (level - v0) * (t - t0) / (v - v0)
            found.append((crossing, "in" if s < 0 else "out"))
        if s:
            side = s
        previous = (t, v)
    return found
