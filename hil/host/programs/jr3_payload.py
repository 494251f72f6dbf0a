"""Host program ``jr3_payload``: a JR3 on a robot flange, streamed over its CAN bridge.

The host talks to the JR3-to-CAN bridge through ``drivers.jr3`` only (the
bridge's own dialect, node 0x20). For each ``[[phase]]`` (``name``, ``mode``
"async" or "sync", ``cutoff_hz``, ``period_us`` for async, ``t_s``,
``until_s``) it sends start async (period and cut-off) or start sync
(cut-off; then the bridge answers every SYNC of the host loop) at ``t_s`` and
stop at ``until_s``. Starting zeroes the offsets (the bridge firmware does),
so a phase should start with the tool at rest: the world swings it only
inside its ``swing`` windows.

The controller side sees the sensor only through the common
:class:`drivers.force_torque.ForceTorqueSensor` interface (``self.sensor``).

Metrics (``metrics.json``), per phase ``<name>.``: ``frames`` (force+moment
pairs received), ``lost_frames`` (gaps in the bridge's frame counter),
``rms_error_force_n`` and ``rms_error_moment_nm`` against the truth (the
world's recorded ``payload.wrench_change.*``: the payload's wrench on the sensor
less its wrench at rest, which the bridge's zeroing removed; one row per host
cycle, linear in between; left out without it),
``lag_ms`` (the delay that best aligns measured and true F_y, by
cross-correlation on a 0.1 ms grid) next to ``theory_lag_ms`` = 1/(2π f_c)
(a first-order filter's low-frequency delay); ``full_scale_*`` as the bridge
reports them.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from drivers.jr3 import Jr3Driver
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.params import node_id
from hil.host.program import HostProgram
from hil.host.truth import TruthLog

PROGRAM_SCHEMA = {"node": node_id(0x20)}
PHASE_SCHEMA = {
    "name": (str, REQUIRED),
    "mode": Param(str, REQUIRED, choices=("async", "sync")),
    "cutoff_hz": Param(float, 0.0, 0.0, 655.35, unit="Hz"),
    "period_us": Param(int, 1000, 125, 10_000_000, unit="us"),
    "t_s": Param(float, REQUIRED, 0.0, unit="s"),
    "until_s": Param(float, REQUIRED, 0.0, unit="s"),
}
SETTLE_S = 0.2  # the bridge's filter settling after a start, left out of the errors
#: the truth this program reads (``hil.worlds.ft.Jr3PayloadWorld.truth``)
WRENCH_CHANGE = "payload.wrench_change"


class WrenchSample(NamedTuple):
    """One force+moment pair from the bridge, in a phase, at the time it was taken."""

    phase: int
    t_s: float
    wrench: np.ndarray


class Jr3PayloadProgram(HostProgram):
    kind = "jr3_payload"
    PARAMS = PROGRAM_SCHEMA
    TABLES = ("program", "phase")

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super().parse(file, data, cell)
        if cell.world != "jr3_payload":
            raise ConfigError(file, "cell.world", "jr3_payload needs the jr3_payload world")
        bridges = sorted(d.node_id for d in cell.devices if d.kind == "jr3_bridge")
        if config["node"] not in bridges:
            raise ConfigError(
                file,
                "program.node",
                f"node {config['node']} is not a jr3_bridge of the cell ({bridges})",
            )
        bridge = next(d for d in cell.devices if d.node_id == config["node"])
        booted_s = bridge.params["init_time_us"] * 1e-6  # its full scales are known from then
        phases = []
        for i, raw in enumerate(data.get("phase", [])):
            where = f"phase[{i}]"
            phase = check_table(file, where, raw, PHASE_SCHEMA)
            if phase["t_s"] < booted_s:
                raise ConfigError(
                    file,
                    f"{where}.t_s",
                    f"{phase['t_s']} s is before the bridge "
                    f"has booted; accepted: >= {booted_s:g} s "
                    "(its init_time_us)",
                )
            if phase["until_s"] <= phase["t_s"]:
                raise ConfigError(file, f"{where}.until_s", "must be after t_s")
            if phases and phase["t_s"] < phases[-1]["until_s"]:
                raise ConfigError(file, f"{where}.t_s", "phases must not overlap")
            phases.append(phase)
        if not phases:
            raise ConfigError(file, "phase", "needs at least one [[phase]] table")
        config["phases"] = phases
        return config

    def __init__(self, config: dict, network, loop):
        super().__init__(config, network, loop)
        self.driver = Jr3Driver(network, config["node"], clock=lambda: loop.t_s)
        self.sensor = self.driver  # what a controller would hold: the common interface
        #: (forces, moments) as the bridge reports them, once it has booted
        self.full_scales: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self.phases = config["phases"]
        self._next = 0
        self._active: dict | None = None
        self.samples: list[WrenchSample] = []
        self.lost_by_phase: dict[int, int] = {}
        self._lost_at_start = 0
        self._phase_start = 0.0

    def setup(self) -> None:
        self.loop.add_driver(self.driver, [])  # async streams need no SYNC barrier; sync
        # phases add the data frames to it while they run, so across processes each
        # SYNC's pair is in before the host goes on

    def update(self, t_s: float) -> None:
        if self.full_scales is None and self.driver.booted:
            self.full_scales = self.driver.full_scales()  # valid once the bridge is initialised
        if self._active is not None and t_s >= self._active["until_s"]:
            self.driver.stop()
            self.loop.forget(self.driver.data_ids)
            self._collect(t_s)
            self.lost_by_phase[self.phases.index(self._active)] = (
                self.driver.lost_frames - self._lost_at_start
            )
            self._active = None
        if (
            self._active is None
            and self._next < len(self.phases)
            and (t_s >= self.phases[self._next]["t_s"])
        ):
            if self.full_scales is None:
                raise RuntimeError(
                    f"jr3_payload: no bootup from JR3 node {self.driver.node_id} "
                    f"by t = {t_s:.3f} s; cannot scale its data"
                )
            self._active = self.phases[self._next]
            self._next += 1
            phase = self._active
            if phase["mode"] == "async":
                self.driver.start_async(phase["cutoff_hz"], phase["period_us"])
            else:
                self.driver.start_sync(phase["cutoff_hz"])
                self.loop.expect(self.driver.data_ids)  # the pair answers every SYNC
            self.driver.clear_samples()
            self._phase_start = t_s
            self._lost_at_start = self.driver.lost_frames
        if self._active is not None:
            self._collect(t_s)

    def _collect(self, t_s: float) -> None:
        index = self.phases.index(self._active)
        for counter, wrench in self.driver.take_samples():
            self.samples.append(WrenchSample(index, self._sample_time(counter, t_s), wrench))

    def _sample_time(self, counter: int, t_s: float) -> float:
        """When a sample was taken: async from the counter and the period (the bridge's
        clock), sync at the SYNC it answered (this cycle)."""
        phase = self._active
        if phase["mode"] == "async":
            first = self.driver.first_counter
            return self._phase_start + ((counter - first) % 65536) * phase["period_us"] * 1e-6
        return t_s

    def host_values(self) -> dict[str, float]:
        reading = self.sensor.reading
        names = ("fx", "fy", "fz", "mx", "my", "mz")
        return {f"jr3.{n}": float(v) for n, v in zip(names, reading.wrench)}

    @staticmethod
    def _truth(truth: TruthLog, t_s: np.ndarray) -> np.ndarray:
        """The wrench change since the zeroing pose at each of ``t_s``, ``(n, 6)``."""
        rows, change = truth.t_s, truth.vector(WRENCH_CHANGE, 6)
        return np.column_stack([np.interp(t_s, rows, change[:, k]) for k in range(6)])

    def metrics(self, truth: TruthLog) -> dict:
        metrics = {}
        if self.full_scales is not None:
            forces, moments = self.full_scales
            for axis, value in zip(("fx", "fy", "fz"), forces):
                metrics[f"full_scale_{axis}_n"] = value
            for axis, value in zip(("mx", "my", "mz"), moments):
                metrics[f"full_scale_{axis}_nm"] = value
        for index, phase in enumerate(self.phases):
            rows = [s for s in self.samples if s.phase == index]
            name = phase["name"]
            metrics[f"{name}.frames"] = len(rows)
            metrics[f"{name}.lost_frames"] = int(self.lost_by_phase.get(index, 0))
            if len(rows) < 10 or truth.empty:
                continue
            t = np.array([r.t_s for r in rows])
            measured = np.array([r.wrench for r in rows])
            keep = t >= phase["t_s"] + SETTLE_S
            if keep.sum() < 10:
                continue  # the run ended before the filter settled
            error = measured[keep] - self._truth(truth, t[keep])
            metrics[f"{name}.rms_error_force_n"] = _rms(np.linalg.norm(error[:, :3], axis=1))
            metrics[f"{name}.rms_error_moment_nm"] = _rms(np.linalg.norm(error[:, 3:], axis=1))
            metrics[f"{name}.lag_ms"] = round(
                self._lag_s(truth, t[keep], measured[keep, 1]) * 1e3, 2
            )
            if phase["cutoff_hz"] > 0:
                metrics[f"{name}.theory_lag_ms"] = round(1e3 / (2 * np.pi * phase["cutoff_hz"]), 2)
        return metrics

    def _lag_s(self, truth: TruthLog, t: np.ndarray, measured: np.ndarray) -> float:
        """The delay of the measurement behind the truth that fits best (least squares over
        0..50 ms in 0.1 ms steps; the truth is sampled once on a 0.1 ms grid)."""
        step = 1e-4
        grid = np.arange(t[0] - 0.05, t[-1] + step, step)
        truth = self._truth(truth, grid)[:, 1]
        lags = np.arange(0.0, 0.05, step)
        costs = [np.mean((measured - np.interp(t - lag, grid, truth)) ** 2) for lag in lags]
        return float(lags[int(np.argmin(costs))])

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import jr3_payload_report  # the figures, loaded at plot time

        return jr3_payload_report.plots(self, report_dir, truth)


def _rms(values: np.ndarray) -> float:
    return round(float(np.sqrt(np.mean(np.square(values)))), 5)
