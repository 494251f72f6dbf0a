"""What every host program is: drivers and controllers on the bus, metrics after the run.

A host program is a class per kind, registered in ``hil.host.programs.PROGRAMS`` like
device kinds and worlds (``hil.params.registry``): ``kind`` names it in a scenario's
``[scenario] program``, ``PARAMS`` is the schema of its ``[program]`` table, ``TABLES``
the scenario tables it reads (besides the cell's), and ``parse`` validates them into
its config before anything starts.

A run then calls, in order: the constructor (drivers are created, nothing is sent),
``setup()`` (SDO configuration, NMT start, joining the host loop's SYNC barrier),
``update(t_s)`` once per host cycle, ``host_values()`` after each update (recorded and
published), and after the last cycle ``metrics(truth)`` and ``plots(report_dir, truth)``.

A program sees only drivers and controllers. What it knows of the rig is what an
experimenter knows, written in its config. Physical truth (where the person really was,
steps the motors really lost) reaches it only as the recorded truth stream
(:class:`hil.host.truth.TruthLog`) passed to ``metrics`` and ``plots``; that log is
empty when the world runs elsewhere, and the truth-based metrics are then left out.
"""

from __future__ import annotations

from pathlib import Path

import canopen

from hil.config import check_table
from hil.host.loop import HostLoop
from hil.host.truth import TruthLog
from hil.params import Param


class HostProgram:
    kind: str = ""
    #: the schema of the ``[program]`` table
    PARAMS: dict[str, Param] = {}
    #: the scenario tables this program reads, besides ``scenario``, ``cell``, ``device``
    #: and ``world``
    TABLES: tuple[str, ...] = ("program",)

    def __init__(self, config: dict, network: canopen.Network, loop: HostLoop):
        self.config = config
        self.network = network
        self.loop = loop

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        """The validated config (``[program]`` against ``PARAMS``); subclasses add their
        own tables and cross-checks against the cell."""
        return check_table(file, "program", data.get("program", {}), cls.PARAMS)

    def setup(self) -> None:
        """Configure and start the devices over the bus, join the SYNC barrier."""

    def update(self, t_s: float) -> None:
        raise NotImplementedError

    def host_values(self) -> dict[str, float]:
        """What the host sees this cycle (recorded on ``/host/values``, published)."""
        return {}

    def metrics(self, truth: TruthLog) -> dict:
        """The figures the scenario promises (``metrics.json``), from the run."""
        return {}

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        return []
