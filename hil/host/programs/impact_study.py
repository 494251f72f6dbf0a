"""Host program ``impact_study``: the impact study's table, struck and measured over the bus.

The study (``safety.impact``) drove a point end-effector (0.04 cm^2) into a passive
lower arm at five decelerations and six stop-point depths and tabulated the energy
density e_A = (1/A) * integral F ds from first contact to the deepest point. This
program runs every cell of that table on the ``impact_study`` world:

- the link (a BLDC drive, cyclic synchronous position, the host's profile at the
  cell's 1 ms cycle) waits at ``home``, accelerates at the cell's deceleration a to the
  contact speed v_c = sqrt(2 a d), cruises at least ``cruise_mm``, and from the skin
  surface (``surface_m``, where the experimenter put the arm) decelerates at a to stop
  exactly d beyond it, the study's stop point; after ``dwell_s`` it goes back home at
  ``retract_accel_mm_s2`` and waits out the cell's ``cell_period_s`` (the arm falls back
  onto its rest). v_c is what deceleration and depth imply for a constant-deceleration
  stop that begins at the surface: 100 mm/s (1000 mm/s^2, 5 mm) to 548 mm/s (5000, 30);
- the JR3 in the dummy streams asynchronously every ``jr3_period_us`` (250 us, the
  bridge's minimum: a 4 kHz subsampling of the 8 kHz head) with the bridge's filter at
  ``jr3_cutoff_hz`` (0: off). The contact lasts 10 to 20 ms and peaks 2.5 to 7 ms after
  touch; sync streaming at the 1 ms cycle would put two or three samples on the rising
  edge, and the first-order filter cuts the peak (50 Hz: -40 %, docs/impact.md). Each
  pair is timed by the bridge's frame counter (unwrapped) from the start command;
- per cell, from the bus only: the force less its baseline (the mean before the
  nominal contact: the bridge's zeroing leaves one sample's noise as offset, -0.07 N
  here, which over a 5 mm stroke is 8 % of the smallest cells' work), contact = the
  sample before it first exceeds ``contact_threshold_n``, deepest = the largest
  encoder position (interpolated to the JR3's sample times); e_A over
  ``contact_area_cm2`` (the study's point end-effector, 0.04 cm^2) and over
  ``compare_area_cm2`` (the cell_safety scenario's tip, 1 cm^2), each flagged against
  2.52 J/cm^2.

Metrics (``metrics.json``), per cell ``d<depth>_a<decel>.``: ``e_a_j_cm2``,
``study_e_a_j_cm2`` (the table), ``error_j_cm2``, ``injury`` / ``study_injury`` (1
above the threshold), ``e_a_compare_j_cm2``, ``injury_compare``, ``work_mj``,
``peak_force_n``, ``baseline_n``, ``depth_mm`` (encoder, contact to deepest),
``contact_speed_mm_s`` (encoder, over the two cycles around contact) next to
``nominal_speed_mm_s`` = sqrt(2 a d), and, from the recorded truth,
``truth_e_a_j_cm2`` (the dummy's own work integral over the same window: the
measurement chain left out) and ``truth_peak_force_n``. Summary: ``cells``,
``rms_error_j_cm2``, ``max_abs_error_j_cm2``,
``flag_agreement`` (cells whose verdict matches the study's), ``injury_cells`` and
``study_injury_cells`` over the study's area, ``injury_cells_compare`` over the
compare area, ``chain_rms_error_j_cm2`` (measured against truth e_A),
``tracking_error_max_mm`` (the link behind its profile during contacts), the areas and
the threshold. Figures: ``impact_study_table.png``, ``impact_study_force.png``
(``impact_study_report``).
"""

from __future__ import annotations

import bisect
import math
from pathlib import Path

import numpy as np

from drivers.bldc_drive import BldcDriveDriver
from drivers.canopen_master import start_all_nodes
from drivers.jr3 import Jr3Driver
from hil.config import REQUIRED, ConfigError, Param
from hil.host.program import HostProgram
from hil.host.truth import TruthLog
from hil.params import node_id
from hil.protocols.cia402 import Mode, State
from safety import impact


def _axis(default, unit: str, low: float, high: float) -> Param:
    return Param(
        list, list(default), length=(1, 10), item=Param(float, REQUIRED, low, high, unit=unit)
    )


PROGRAM_SCHEMA = {
    "link_node": node_id(2),
    "jr3_node": node_id(0x20),
    "surface_m": Param(float, 0.0, -0.15, 0.15, unit="m", doc="skin surface (drive coordinates)"),
    "decelerations_mm_s2": _axis(impact.DECELERATIONS_MM_S2, "mm/s^2", 100.0, 20_000.0),
    "stop_depths_mm": _axis(impact.STOP_DEPTHS_MM, "mm", 1.0, 40.0),
    "cruise_mm": Param(
        float, 15.0, 0.0, 50.0, unit="mm", doc="at least, at v_c before contact (drive settles)"
    ),
    "dwell_s": Param(float, 0.05, 0.0, 1.0, unit="s", doc="at the stop point"),
    "retract_accel_mm_s2": Param(float, 5000.0, 100.0, 20_000.0, unit="mm/s^2"),
    "cell_period_s": Param(float, 1.2, 0.1, 10.0, unit="s", doc="one strike and the settling"),
    "first_strike_s": Param(float, 0.3, 0.0, unit="s"),
    "jr3_start_s": Param(float, 0.2, 0.0, unit="s", doc="after the bridge's boot"),
    "jr3_period_us": Param(int, 250, 250, 10_000, unit="us", doc="async streaming period"),
    "jr3_cutoff_hz": Param(
        float, 0.0, 0.0, 655.35, unit="Hz", doc="the bridge's filter (0: the raw head samples)"
    ),
    "contact_threshold_n": Param(float, 0.3, 0.0, low_open=True, unit="N"),
    "contact_area_cm2": Param(
        float,
        impact.POINT_END_EFFECTOR_AREA_CM2,
        0.0,
        low_open=True,
        unit="cm^2",
        doc="the study's point end-effector (safety.impact)",
    ),
    "compare_area_cm2": Param(
        float, 1.0, 0.0, low_open=True, unit="cm^2", doc="cell_safety's tip, for the flip"
    ),
}
#: the truth this program reads (``hil.worlds.impact_study.ImpactStudyWorld.truth``)
TRUE_WORK, TRUE_PEAK = "dummy.work_mj", "dummy.peak_force_n"
#: the force before a strike's nominal contact, less this, is its baseline (nothing touches)
BASELINE_MARGIN_S = 0.01
#: operation enabled in the statusword (no other state's bits match: State's decoding,
#: without its walk over the enum every cycle)
_ENABLED_MASK, _ENABLED_BITS = State.OPERATION_ENABLED.value


class Segment:
    """Constant acceleration from ``t0`` for ``duration`` s: x(t) = x0 + v0 s + a s^2 / 2."""

    __slots__ = ("t0", "duration", "x0", "v0", "a")

    def __init__(self, t0: float, duration: float, x0: float, v0: float, a: float):
        self.t0, self.duration, self.x0, self.v0, self.a = t0, duration, x0, v0, a

    @property
    def end(self) -> tuple[float, float, float]:
        s = self.duration
        return self.t0 + s, self.x0 + self.v0 * s + 0.5 * self.a * s * s, self.v0 + self.a * s


def strike_segments(
    t0: float, home: float, surface: float, depth: float, decel: float, retract: float, dwell: float
) -> tuple[list[Segment], float, float]:
    """The link's profile for one strike (m, s): home -> v_c -> cruise -> surface ->
    stop at ``surface + depth`` -> dwell -> home. Returns the segments, the time of
    contact and the time the link is back home."""
    v_c = math.sqrt(2.0 * decel * depth)
    run_up = v_c * v_c / (2.0 * decel)  # = depth
    cruise = (surface - home) - run_up
    segments = [Segment(t0, v_c / decel, home, 0.0, decel)]
    t, x, v = segments[-1].end
    segments.append(Segment(t, cruise / v_c, x, v_c, 0.0))
    t_contact, x, v = segments[-1].end
    segments.append(Segment(t_contact, v_c / decel, x, v_c, -decel))
    t, x, _ = segments[-1].end
    segments.append(Segment(t, dwell, x, 0.0, 0.0))
    t, x, _ = segments[-1].end
    half = math.sqrt((x - home) / retract)  # triangular: accelerate back, brake to home
    segments.append(Segment(t, half, x, 0.0, -retract))
    t, x, v = segments[-1].end
    segments.append(Segment(t, half, x, v, retract))
    return segments, t_contact, segments[-1].end[0]


class ImpactStudyProgram(HostProgram):
    kind = "impact_study"
    PARAMS = PROGRAM_SCHEMA

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super().parse(file, data, cell)
        if cell.world != "impact_study":
            raise ConfigError(
                file, "cell.world", "the impact_study program needs the impact_study world"
            )
        kinds = {d.node_id: d.kind for d in cell.devices}
        for key, kind in (("link_node", "bldc_drive"), ("jr3_node", "jr3_bridge")):
            if kinds.get(config[key]) != kind:
                nodes = sorted(n for n, k in kinds.items() if k == kind)
                raise ConfigError(
                    file,
                    f"program.{key}",
                    f"node {config[key]} is not a {kind} of the cell; accepted: {nodes}",
                )
        if config["first_strike_s"] < config["jr3_start_s"]:
            raise ConfigError(file, "program.first_strike_s", "must be at or after jr3_start_s")
        home = config["surface_m"] - (max(config["stop_depths_mm"]) + config["cruise_mm"]) * 1e-3
        if home < -0.149 or config["surface_m"] + max(config["stop_depths_mm"]) * 1e-3 > 0.149:
            raise ConfigError(
                file,
                "program.surface_m",
                "home (surface - deepest stop - cruise) and the deepest stop point must lie "
                "inside the drive's travel (-0.15 .. 0.15 m)",
            )
        for depth in config["stop_depths_mm"]:
            for decel in config["decelerations_mm_s2"]:
                _, t_contact, t_home = strike_segments(
                    0.0,
                    home,
                    config["surface_m"],
                    depth * 1e-3,
                    decel * 1e-3,
                    config["retract_accel_mm_s2"] * 1e-3,
                    config["dwell_s"],
                )
                if t_home > config["cell_period_s"]:
                    raise ConfigError(
                        file,
                        "program.cell_period_s",
                        f"the strike to {depth:g} mm at {decel:g} mm/s^2 takes "
                        f"{t_home:.3f} s; accepted: >= {t_home:.3f} s",
                    )
        config["home_m"] = home
        link = next(d for d in cell.devices if d.node_id == config["link_node"])
        config["start_m"] = link.params.get("start_position_m", 0.0)  # where it was put
        return config

    def __init__(self, config: dict, network, loop):
        super().__init__(config, network, loop)
        self.link = BldcDriveDriver(network, config["link_node"])
        self.jr3 = Jr3Driver(network, config["jr3_node"], clock=lambda: loop.t_s)
        self.cells: list[dict] = []  # one per strike: depth, decel, times, study value
        table = dict(
            (((d, a), float(impact.ENERGY_DENSITY_TABLE_J_CM2[i, j])))
            for i, d in enumerate(impact.STOP_DEPTHS_MM)
            for j, a in enumerate(impact.DECELERATIONS_MM_S2)
        )
        segments: list[Segment] = []
        t0 = config["first_strike_s"]
        for depth in config["stop_depths_mm"]:
            for decel in config["decelerations_mm_s2"]:
                cell, t_contact, t_home = strike_segments(
                    t0,
                    config["home_m"],
                    config["surface_m"],
                    depth * 1e-3,
                    decel * 1e-3,
                    config["retract_accel_mm_s2"] * 1e-3,
                    config["dwell_s"],
                )
                segments.extend(cell)
                self.cells.append(
                    {
                        "cell_depth_mm": depth,
                        "decel_mm_s2": decel,
                        "t_start": t0,
                        "t_contact": t_contact,
                        "t_stop": cell[2].end[0],
                        "t_end": t0 + config["cell_period_s"],
                        "study": table.get((depth, decel)),
                    }
                )
                t0 += config["cell_period_s"]
        self.segments = segments
        self._segment_starts = [segment.t0 for segment in segments]
        self.end_s = t0
        self._streaming = False
        self._counter: int | None = None  # the last JR3 frame counter, and pairs since the first
        self._pairs = 0
        self.rows: list[tuple[float, float, float]] = []  # per cycle: t, reference, encoder
        self.forces: list[tuple[float, float]] = []  # per JR3 pair: t (its counter), F_z

    def reference_m(self, t_s: float) -> float:
        """The link's profile at ``t_s`` (home before the first and after the last strike)."""
        k = bisect.bisect_right(self._segment_starts, t_s) - 1
        if k >= 0:
            segment = self.segments[k]
            s = t_s - segment.t0
            if s < segment.duration:
                return segment.x0 + segment.v0 * s + 0.5 * segment.a * s * s
        return self.config["home_m"]

    # --- set-up and the cycle --------------------------------------------------------
    def setup(self) -> None:
        cycle_us = self.loop.period_us
        tpdos = self.link.configure(int(Mode.CYCLIC_SYNC_POSITION), cycle_us=cycle_us)
        self.link.command_position(self.config["start_m"])  # CSP: the first target where
        start_all_nodes(self.network)  # the link stands
        self.link.enable()
        self.loop.add_driver(self.link, tpdos)
        self.loop.add_driver(self.jr3, [])

    def update(self, t_s: float) -> None:
        config = self.config
        link = self.link
        if not self._streaming and t_s >= config["jr3_start_s"]:
            if not self.jr3.booted:  # at a set time: a decision on the bootup frame would
                raise RuntimeError(  # differ across processes
                    f"impact_study: no bootup from JR3 node {self.jr3.node_id} by t = {t_s:.3f} s"
                )
            self.jr3.full_scales()  # the data frames' scaling, valid once it has booted
            self.jr3.start_async(config["jr3_cutoff_hz"], config["jr3_period_us"])  # zeroes the
            self._stream_start_s = t_s  # offsets: no contact yet
            self._streaming = True
        if link.statusword & _ENABLED_MASK == _ENABLED_BITS:  # operation enabled
            period = self.loop.period_us * 1e-6
            if t_s < config["first_strike_s"]:  # from where it stands to home, linearly
                share = min(1.0, t_s / config["first_strike_s"])
                target = config["start_m"] + (config["home_m"] - config["start_m"]) * share
            else:
                target = self.reference_m(t_s + period)  # applies at the next SYNC
            link.command_position(target)
        self.rows.append((t_s, self.reference_m(t_s), link.position_m))
        if self._streaming:
            samples = self.jr3.take_samples()
            if samples:
                self._take_forces(samples)

    def _take_forces(self, samples) -> None:
        """Each pair's F_z at its time, from the bridge's counter (unwrapped: uint16 is
        16.4 s at 250 us) since the stream's start."""
        period = self.config["jr3_period_us"] * 1e-6
        start = self._stream_start_s
        last, pairs = self._counter, self._pairs
        append = self.forces.append
        for counter, wrench in samples:
            if last is not None:
                pairs += (counter - last) % 65536
            last = counter
            append((start + pairs * period, float(wrench[2])))
        self._counter, self._pairs = last, pairs

    def host_values(self) -> dict[str, float]:
        if not self.rows:
            return {}
        t, reference, position = self.rows[-1]
        force = self.forces[-1][1] if self.forces else 0.0
        return {"link.reference_m": reference, "link.position_m": position, "jr3.fz_n": force}

    # --- the table -------------------------------------------------------------------
    def _strike(self, t, x, f, cell: dict) -> dict | None:
        """One strike from the bus: F at the JR3's sample times ``t``, the encoder
        interpolated to them (``x``); contact to deepest."""
        inside = np.flatnonzero((t >= cell["t_start"]) & (t < cell["t_end"]))
        before = (t >= cell["t_start"]) & (t < cell["t_contact"] - BASELINE_MARGIN_S)
        if not len(inside) or not before.any():
            return None
        baseline = float(np.mean(f[before]))  # the bridge's residual offset after zeroing
        f = f - baseline
        touching = inside[f[inside] > self.config["contact_threshold_n"]]
        if not len(touching):
            return None
        first = max(int(touching[0]) - 1, int(inside[0]))
        stop = inside[t[inside] <= cell["t_stop"] + self.config["dwell_s"]]
        deepest = int(stop[np.argmax(x[stop])])
        if deepest <= first:
            return None
        segment = slice(first, deepest + 1)
        return {
            "baseline_n": baseline,
            "work_j": impact.energy_density_j_cm2(f[segment], x[segment], 1.0),
            "peak_force_n": float(np.max(f[segment])),
            "depth_mm": float(x[deepest] - x[first]) * 1e3,
            "window": (float(t[first]), float(t[deepest])),
        }

    def table(self, truth: TruthLog | None = None) -> list[dict]:
        """Every strike's figures from the bus, and from the truth log when it has them."""
        rows, forces = np.array(self.rows, dtype=float), np.array(self.forces, dtype=float)
        if not len(rows) or not len(forces):
            return []
        t_enc, x_enc = rows[:, 0], rows[:, 2]
        t, f = forces[:, 0], forces[:, 1]
        x = np.interp(t, t_enc, x_enc)  # the link moves smoothly: um-exact at 1 ms
        have_truth = truth is not None and not truth.empty
        out = []
        area, compare = self.config["contact_area_cm2"], self.config["compare_area_cm2"]
        for cell in self.cells:
            strike = self._strike(t, x, f, cell)
            if strike is None:
                out.append({**cell, "hit": False})
                continue
            work = strike["work_j"]
            lo, hi = strike["window"]
            row = {**cell, **strike, "hit": True, "e_a": work / area, "e_a_compare": work / compare}
            row["contact_speed_mm_s"] = (
                float(
                    (np.interp(lo + 1e-3, t_enc, x_enc) - np.interp(lo - 1e-3, t_enc, x_enc)) / 2e-3
                )
                * 1e3
            )
            during = (t_enc >= lo) & (t_enc <= hi)
            reference = np.array([self.reference_m(v) for v in t_enc[during]])
            row["tracking_mm"] = float(np.max(np.abs(reference - x_enc[during]), initial=0.0)) * 1e3
            if have_truth:
                t_true = truth.t_s
                work_mj = truth.column(TRUE_WORK)
                span = (t_true >= cell["t_start"]) & (t_true < cell["t_end"])
                row["truth_e_a"] = (
                    float(np.interp(hi, t_true, work_mj) - np.interp(lo, t_true, work_mj))
                    * 1e-3
                    / area
                )
                row["truth_peak_force_n"] = float(np.max(truth.column(TRUE_PEAK)[span]))
            out.append(row)
        return out

    def metrics(self, truth: TruthLog) -> dict:
        threshold = impact.INJURY_ENERGY_DENSITY_J_CM2
        metrics: dict = {
            "contact_area_cm2": self.config["contact_area_cm2"],
            "compare_area_cm2": self.config["compare_area_cm2"],
            "threshold_j_cm2": threshold,
            "jr3_cutoff_hz": self.config["jr3_cutoff_hz"],
            "jr3_period_us": self.config["jr3_period_us"],
        }
        rows = self.table(truth)
        errors, chain, agree, tracking = [], [], 0, []
        counts = {"injury_cells": 0, "study_injury_cells": 0, "injury_cells_compare": 0}
        for row in rows:
            name = f"d{row['cell_depth_mm']:g}_a{row['decel_mm_s2']:g}"
            if not row["hit"]:
                metrics[f"{name}.hit"] = 0
                continue
            injury = int(bool(impact.injury_check(row["e_a"])))
            injury_compare = int(bool(impact.injury_check(row["e_a_compare"])))
            cell = {
                "e_a_j_cm2": round(row["e_a"], 4),
                "injury": injury,
                "e_a_compare_j_cm2": round(row["e_a_compare"], 5),
                "injury_compare": injury_compare,
                "work_mj": round(row["work_j"] * 1e3, 3),
                "peak_force_n": round(row["peak_force_n"], 3),
                "baseline_n": round(row["baseline_n"], 4),
                "depth_mm": round(row["depth_mm"], 3),
                "contact_speed_mm_s": round(row["contact_speed_mm_s"], 1),
                "nominal_speed_mm_s": round(
                    math.sqrt(2.0 * row["decel_mm_s2"] * row["cell_depth_mm"]), 1
                ),
            }
            counts["injury_cells"] += injury
            counts["injury_cells_compare"] += injury_compare
            if row["study"] is not None:
                study_injury = int(bool(impact.injury_check(row["study"])))
                cell.update(
                    study_e_a_j_cm2=float(row["study"]),
                    error_j_cm2=round(float(row["e_a"] - row["study"]), 4),
                    study_injury=study_injury,
                )
                errors.append(row["e_a"] - row["study"])
                agree += int(injury == study_injury)
                counts["study_injury_cells"] += study_injury
            if "truth_e_a" in row:
                cell["truth_e_a_j_cm2"] = round(row["truth_e_a"], 4)
                cell["truth_peak_force_n"] = round(row["truth_peak_force_n"], 3)
                chain.append(row["e_a"] - row["truth_e_a"])
            tracking.append(row["tracking_mm"])
            metrics.update({f"{name}.{k}": v for k, v in cell.items()})
        metrics["cells"] = sum(1 for r in rows if r["hit"])
        metrics.update(counts)
        if errors:
            metrics["rms_error_j_cm2"] = round(float(np.sqrt(np.mean(np.square(errors)))), 4)
            metrics["max_abs_error_j_cm2"] = round(float(np.max(np.abs(errors))), 4)
            metrics["flag_agreement"] = agree
            metrics["study_cells"] = len(errors)
        if chain:
            metrics["chain_rms_error_j_cm2"] = round(float(np.sqrt(np.mean(np.square(chain)))), 5)
        if tracking:
            metrics["tracking_error_max_mm"] = round(max(tracking), 4)
        return metrics

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import impact_study_report  # the figures, loaded at plot time

        return impact_study_report.plots(self, report_dir, truth)
