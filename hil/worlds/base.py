"""What every world is: plants shared by several devices, stepped with the device side.

A world couples the devices of a cell to one physical model (``step``) and says what is
physically true (``truth``), which the run records like any other stream; host programs
read that record after the run (``hil.host.truth``), never the world itself.
"""

from __future__ import annotations


class World:
    """Base of the worlds: ``step(now_us)`` after the devices' SYNC step, ``truth(now_us)``.

    ``truth`` returns flat names to floats (arrays as ``name.0``, ``name.1``...), the
    shape of a device's ``world_state()``; the default has none."""

    kind: str = ""

    def step(self, now_us: int) -> None:
        raise NotImplementedError

    def truth(self, now_us: int) -> dict[str, float]:
        return {}
