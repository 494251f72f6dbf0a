"""Host program of the cell_safety scenario: a cell that works while the safety PLC watches.

What runs (bus only): the XY stage (drives 2, 3, cyclic synchronous velocity)
traces a circle, the stepper tentacle (cards 4-6, the tentacle program's
shapes) bends through its shapes, the JR3 streams its forces (the PLC's
contact-force input), and a cell controller asks the PLC for the target mode
one step at a time (M1 -> M2 -> M3), again every ``request_period_s`` while
it is not there. It is a task-level controller that is deliberately unaware
of speed limits -- it commands its nominal speeds and the drives clamp them --
but it does pause its references while the PLC requests a stop, as a cell
controller that reads the PLC's status does. After an emergency stop it
stops asking: an e-stop reset is a person's decision.

Metrics (``metrics.json``; names are this scenario's interface):

- per "in" crossing of a mode border by the person (M3's 1.50 m, M2's 1.10 m,
  the world's recorded truth ``human.distance_m``), named ``cross<k>_<border>``: ``..._latency_ms``
  from the
  person reaching the PLC's effective border (border + the separation
  allowance 0x2450, where the PLC acts) to the lower limit being in force at
  every drive (their safe-speed SRDOs), and ``..._lead_ms``, how long before
  the person reached the border itself that was (positive = in time);
  ``limit_latency_ms_max``, ``limit_lead_ms_min`` over all crossings;
- ``overspeed_after_reaction_mm_s``: the largest amount by which any drive's
  speed (its safe-speed SRDO) exceeded the limit the PLC commanded, counted
  from ``reaction_s`` after each change of that limit, while no stop is
  requested (should be 0); ``overspeed_max_mm_s``: the same over the whole
  run (the transient while a drive slows down to a new limit);
  ``stop_drift_max_mm_s``: the largest speed of any drive during a stop,
  from ``reaction_s`` after it began (a drive holding standstill against a
  push);
- ``requests``, ``rejected_requests``, ``stops`` (the PLC's counts),
  ``emergency_stops``, ``operational_stops`` (onsets seen in the command),
  ``es_cause`` (the EMCY code of the last emergency-stop cause, 0 = none),
  ``final_mode``, ``time_in_m1_s`` / ``_m2_s`` / ``_m3_s``;
- ``clamp_emcys`` (EMCY 0xFF03 from the drives: the host asked for more than
  the limit), ``safety_stop_emcys`` (0xFF04), ``contact_force_max_n``;
- the contact (``safety.impact``): ``contact_work_mj`` (integral F ds from the
  first contact to the deepest point, the stage's displacement along
  ``contact_direction_deg``), ``contact_energy_density_j_cm2`` (e_A: that work over
  ``contact_area_cm2``, the stage tip's area, 1 cm^2 by default: an assumption of
  this cell, no source) and ``contact_injury_risk`` (1 above 2.52 J/cm^2); beside
  them the same over the impact study's point end-effector, ``study_area_cm2`` =
  0.04 cm^2 (the area the 2.52 J/cm^2 threshold was measured with):
  ``contact_energy_density_study_area_j_cm2``, ``contact_injury_risk_study_area``;
  ``contact_injury_area_cm2``: the area below which this contact's work exceeds the
  threshold (the verdict flips there); ``contact_depth_mm``,
  ``contact_below_no_pain_force`` (1 at or below 130 N);
- ``bus_frames_per_cycle``, ``bus_bits_per_cycle``, ``bus_load_pct``: the
  SYNC-driven traffic (``hil.host.bus_budget``), and the tentacle's own metrics
  prefixed ``tentacle_`` (``hil.host.programs.tentacle``).

Plot ``cell_safety.png`` (``cell_safety_report``): distance, level, mode and stop, speeds and limit,
contact force and force limit over time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from drivers.bldc_drive import BldcDriveDriver
from drivers.canopen_master import start_all_nodes
from drivers.jr3 import Jr3Driver
from drivers.safety_plc import SafetyPlcDriver
from hil.host import bus_budget
from hil.host.program import HostProgram
from hil.host.truth import TruthLog, crossings
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.params import node_id
from hil.host.programs.tentacle import SHAPE_SCHEMA, TentacleProgram, ramp_schema
from hil.protocols import safe_motion as sm
from hil.protocols.cia402 import Mode, QuickStopOption, State
from safety import impact
from safety.modes import DEFAULT_MODES


def _seconds(default: float) -> Param:
    return Param(float, default, 0.0, unit="s")


PROGRAM_SCHEMA = {
    "plc_node": node_id(1),
    "xy_nodes": Param(list, [2, 3], length=2, item=node_id()),
    "tentacle_nodes": Param(
        list, [4, 5, 6], length=(0, 3), item=node_id(), doc="three stepper cards, or none"
    ),
    "jr3_node": node_id(0x20),
    "target_mode": Param(int, 3, 1, 4, doc="M1..M4"),
    "request_period_s": Param(float, 0.5, 0.001, unit="s"),
    "first_request_s": _seconds(0.3),
    "motion_start_s": _seconds(1.0),
    "xy_radius_m": Param(float, 0.08, 0.0, 0.15, unit="m", doc="inside the drives' travel"),
    "xy_frequency_hz": Param(float, 1.0, 0.0, 50.0, unit="Hz"),
    "xy_gain_1_s": Param(float, 20.0, 0.0, unit="1/s"),
    "jr3_period_us": Param(int, 10_000, 125, 10_000_000, unit="us"),
    "jr3_cutoff_hz": Param(float, 50.0, 0.0, 655.35, unit="Hz"),
    "jr3_start_s": _seconds(0.2),
    "reaction_s": _seconds(0.3),
    "borders_m": Param(list, [1.5, 1.1], length=2, item=Param(float, REQUIRED, 0.0, unit="m")),
    "contact_area_cm2": Param(
        float,
        1.0,
        0.0,
        low_open=True,
        unit="cm^2",
        doc="the stage tip's contact area: this cell's assumption, no source",
    ),
    "study_area_cm2": Param(
        float,
        impact.POINT_END_EFFECTOR_AREA_CM2,
        0.0,
        low_open=True,
        unit="cm^2",
        doc="the impact study's point end-effector (safety.impact), reported beside",
    ),
    "contact_direction_deg": Param(float, 180.0, -360.0, 360.0, unit="deg"),
    **ramp_schema(4000, 16000.0, 60000.0, 120000.0, 1500000.0),
}
MODE_NAMES = {1: "M1", 2: "M2", 3: "M3", 4: "M4"}
TENTACLE_METRICS = (
    "shapes",
    "start_skew_max_cycles",
    "lost_steps_total",
    "peak_load_torque_nm",
)  # moves slowed or stopped by the PLC do not end
_ENABLED_MASK, _ENABLED_BITS = State.OPERATION_ENABLED.value  # the statusword decoding
STOP_CAUSE_MIN = 0xFF30  # EMCY codes of emergency-stop causes (safety.modes.EventCode)
#: the truth this program reads (``hil.worlds.cell_safety.CellSafetyWorld.truth``)
DISTANCE = "human.distance_m"


def sample_dtype(n_drives: int) -> np.dtype:
    """One host cycle as the program saw it: the PLC's view, the command, the drives."""
    return np.dtype(
        [
            ("t_s", float),
            ("scanner_m", float),
            ("level", float),
            ("mode", float),
            ("stop", float),
            ("speed_limit_mm_s", float),
            ("force_limit_n", float),
            ("max_speed_mm_s", float),
            ("max_limit_in_force_mm_s", float),
            ("contact_force_n", float),
            ("x_m", float),
            ("y_m", float),
            ("speeds_mm_s", float, (n_drives,)),
        ]
    )


class CellSafetyProgram(HostProgram):
    kind = "cell_safety"
    PARAMS = PROGRAM_SCHEMA
    TABLES = ("program", "shape")

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super().parse(file, data, cell)
        if len(config["tentacle_nodes"]) not in (0, 3):
            raise ConfigError(
                file,
                "program.tentacle_nodes",
                "expected three stepper_card nodes, or [] (no tentacle)",
            )
        kinds = {d.node_id: d.kind for d in cell.devices}
        for key, kind, nodes in (
            ("plc_node", "safety_plc", [config["plc_node"]]),
            ("xy_nodes", "bldc_drive", config["xy_nodes"]),
            ("tentacle_nodes", "stepper_card", config["tentacle_nodes"]),
        ):
            for node in nodes:
                if kinds.get(node) != kind:
                    raise ConfigError(
                        file, f"program.{key}", f"node {node} is not a {kind} of the cell"
                    )
        shapes = []
        for i, raw in enumerate(data.get("shape", [])):
            shapes.append(check_table(file, f"shape[{i}]", raw, SHAPE_SCHEMA))
        config["shapes"] = shapes
        if config["tentacle_nodes"] and not shapes:
            raise ConfigError(file, "shape", "the tentacle needs at least one [[shape]] table")
        return config

    def __init__(self, config: dict, network, loop):
        super().__init__(config, network, loop)
        self.xy_nodes = config["xy_nodes"]
        self.tentacle_nodes = config["tentacle_nodes"]
        self.drive_nodes = [*self.xy_nodes, *self.tentacle_nodes]
        self.plc = SafetyPlcDriver(
            network, config["plc_node"], drive_nodes=self.drive_nodes, clock=lambda: loop.t_s
        )
        self.xy = [BldcDriveDriver(network, node) for node in self.xy_nodes]
        self.jr3 = Jr3Driver(network, config["jr3_node"], clock=lambda: loop.t_s)
        self.tentacle = None
        if self.tentacle_nodes:
            tentacle_config = {
                k: config[k]
                for k in (
                    "steps_per_rev",
                    "max_speed_sps",
                    "acceleration_sps2",
                    "deceleration_sps2",
                    "jerk_sps3",
                )
            }
            tentacle_config.update(nodes=self.tentacle_nodes, shapes=config["shapes"])
            self.tentacle = TentacleProgram(tentacle_config, network, loop)
        self.requests = 0
        self._last_request_s = -math.inf
        self._streaming = False
        self._phase = 0.0  # the XY circle's phase, frozen while the PLC asks for a stop
        self._last_t = 0.0
        self._es_seen = False
        self.samples: list[tuple] = []  # rows of sample_dtype
        self.budget = None  # the cyclic traffic on the bus, once set up

    # --- set-up ------------------------------------------------------------------------
    def setup(self) -> None:
        cycle_us = self.loop.period_us
        plc_tpdos = self.plc.configure(cycle_us=cycle_us)
        self.allowance_m = self.plc.separation_allowance_m()
        xy_tpdos = [
            drive.configure(int(Mode.CYCLIC_SYNC_VELOCITY), cycle_us=cycle_us) for drive in self.xy
        ]
        for drive in self.xy:  # ES: quick-stop ramp, then hold standstill with power on, so
            drive.set_quick_stop_option(QuickStopOption.QUICK_STOP_RAMP_STAY)  # a push cannot move
            # the unbraked stage
        if self.tentacle is not None:
            for driver in self.tentacle.drivers:
                self.tentacle.configure(driver)
        # one NMT start for all: the PLC (lowest node-ID) starts first and its command
        # pair reaches every drive as it enters operational, so all are valid at once
        start_all_nodes(self.network)
        for drive, tpdos in zip(self.xy, xy_tpdos):
            drive.enable()
            self.loop.add_driver(drive, tpdos)
        if self.tentacle is not None:
            for driver in self.tentacle.drivers:
                self.tentacle.enable(driver)
        self.loop.add_driver(self.plc, plc_tpdos)
        self.loop.add_driver(self.jr3, [])
        drivers = [self.plc, *self.xy, *(self.tentacle.drivers if self.tentacle else [])]
        self.budget = bus_budget.cycle_budget(drivers, self.loop.period_us)
        bus_budget.warn_if_over_budget(
            self.budget, "cell_safety", "A longer cycle or fewer cyclic TPDOs would fit"
        )

    # --- the cycle --------------------------------------------------------------------
    def update(self, t_s: float) -> None:
        config = self.config
        plc = self.plc
        if not self._streaming and t_s >= config["jr3_start_s"]:
            # at a set time, not on seeing the bootup: the bootup frame is not in the SYNC
            # barrier, and a decision on it would differ across processes
            if not self.jr3.booted:
                raise RuntimeError(
                    f"cell_safety: no bootup from JR3 node {self.jr3.node_id} by t = {t_s:.3f} s"
                )
            self.jr3.start_async(config["jr3_cutoff_hz"], config["jr3_period_us"])
            self._streaming = True
        if plc.stop == 2:
            self._es_seen = True
        if (
            not self._es_seen
            and t_s >= config["first_request_s"]
            and plc.mode < config["target_mode"]
            and t_s - self._last_request_s >= config["request_period_s"]
        ):
            plc.request_mode(plc.mode + 1)  # gradual: one level at a time
            self.requests += 1
            self._last_request_s = t_s
        dt = t_s - self._last_t
        self._last_t = t_s
        moving = t_s >= config["motion_start_s"] and plc.stop == 0
        if moving:
            self._phase += 2 * math.pi * config["xy_frequency_hz"] * dt
        self._command_xy(moving)
        if self.tentacle is not None and t_s >= config["motion_start_s"]:
            self.tentacle.update(t_s - config["motion_start_s"])
        self._sample(t_s)

    def _command_xy(self, moving: bool) -> None:
        r, w = self.config["xy_radius_m"], 2 * math.pi * self.config["xy_frequency_hz"]
        reference = (r * math.cos(self._phase) - r, r * math.sin(self._phase))
        feedforward = (-r * w * math.sin(self._phase), r * w * math.cos(self._phase))
        for drive, p_ref, v_ff in zip(self.xy, reference, feedforward):
            # operation enabled, decoded from the statusword's bits (State.from_statusword
            # walks the enum's members in Python; the drives ask every cycle)
            if (
                drive.statusword & _ENABLED_MASK != _ENABLED_BITS
                and drive.state is not State.OPERATION_ENABLED  # (raises on a bad word)
            ):
                continue
            correction = self.config["xy_gain_1_s"] * (p_ref - drive.position_m)
            drive.command_velocity((v_ff if moving else 0.0) + correction)

    def _sample(self, t_s: float) -> None:
        plc, speeds = self.plc, self.plc.safe_speeds
        command = plc.command
        drive_speeds = [speeds[n].speed_mm_s if n in speeds else 0 for n in self.drive_nodes]
        in_force = [speeds[n].limit_mm_s if n in speeds else sm.NO_LIMIT for n in self.drive_nodes]
        self.samples.append(
            (
                t_s,
                plc.distance_m,
                plc.level,
                plc.mode,
                plc.stop,
                math.nan if command is None else command.speed_limit_mm_s,
                math.nan if command is None else command.force_limit_n,
                max(drive_speeds),
                max(in_force),
                plc.contact_force_n,
                *(drive.position_m for drive in self.xy),
                drive_speeds,
            )
        )

    def host_values(self) -> dict[str, float]:
        """What the host sees this cycle (recorded on ``/host/values``)."""
        plc = self.plc
        values = {
            "plc.mode": plc.mode,
            "plc.stop": plc.stop,
            "plc.level": plc.level,
            "plc.speed_limit_mm_s": plc.speed_limit_raw,
            "plc.arm_speed_mm_s": plc.arm_speed_mm_s,
            "plc.distance_m": plc.distance_m,
            "plc.contact_force_n": plc.contact_force_n,
        }
        for drive in self.xy:
            values[f"node{drive.node_id}.position_m"] = drive.position_m
        return values

    # --- metrics ------------------------------------------------------------------------
    def _array(self) -> np.ndarray:
        return np.array(self.samples, dtype=sample_dtype(len(self.drive_nodes)))

    def metrics(self, truth: TruthLog) -> dict:
        data = self._array()
        t, limit, speed = data["t_s"], data["speed_limit_mm_s"], data["max_speed_mm_s"]
        period = self.loop.period_us * 1e-6
        metrics: dict[str, float] = {
            "requests": self.requests,
            "rejected_requests": int(self.plc.rejected),
            "final_mode": int(self.plc.mode),
            **{
                f"time_in_m{m}_s": round(float(np.sum(data["mode"] == m)) * period, 3)
                for m in (1, 2, 3)
            },
            "clamp_emcys": self.plc.emcy_codes().count(sm.SPEED_LIMIT_EXCEEDED_EMCY),
            "safety_stop_emcys": self.plc.emcy_codes().count(sm.SAFETY_STOP_EMCY),
            "contact_force_max_n": round(float(np.max(data["contact_force_n"])), 2),
        }
        stops = data["stop"]
        onsets = np.flatnonzero((stops[1:] != stops[:-1]) & (stops[1:] != 0)) + 1
        metrics["emergency_stops"] = int(np.sum(stops[onsets] == 2))
        metrics["operational_stops"] = int(np.sum(stops[onsets] == 1))
        metrics["stops"] = int(metrics["emergency_stops"] + metrics["operational_stops"])
        es_causes = [
            e.code
            for e in self.plc.emcys
            if e.node == self.plc.node_id and e.code >= STOP_CAUSE_MIN
        ]
        metrics["es_cause"] = es_causes[-1] if es_causes else 0
        running = stops == 0  # while stopped the limit field is 0: that is a stop
        valid = ~np.isnan(limit) & (limit != sm.NO_LIMIT) & running
        over = np.where(valid, speed - limit, -np.inf)
        metrics["overspeed_max_mm_s"] = round(max(0.0, float(np.max(over, initial=0.0))), 1)
        settled = np.zeros_like(valid)
        last_change = -math.inf
        for i in range(len(t)):
            if i and limit[i] != limit[i - 1]:
                last_change = t[i]
            settled[i] = valid[i] and t[i] - last_change >= self.config["reaction_s"]
        metrics["overspeed_after_reaction_mm_s"] = round(
            max(0.0, float(np.max(np.where(settled, speed - limit, 0.0), initial=0.0))), 1
        )
        stopped = np.zeros_like(settled)
        since = -math.inf
        for i in range(len(t)):
            if i and stops[i] != stops[i - 1]:
                since = t[i]
            stopped[i] = stops[i] != 0 and t[i] - since >= self.config["reaction_s"]
        metrics["stop_drift_max_mm_s"] = round(
            float(np.max(np.where(stopped, speed, 0.0), initial=0.0)), 1
        )
        metrics.update(self._crossings(t, data["max_limit_in_force_mm_s"], truth))
        metrics.update(self._contact(data))
        metrics.update(bus_budget.budget_metrics(self.budget))
        if self.tentacle is not None:
            metrics.update(
                {
                    f"tentacle_{k}": v
                    for k, v in self.tentacle.metrics(truth).items()
                    if k in TENTACLE_METRICS
                }
            )
        return metrics

    def _crossings(self, t: np.ndarray, in_force: np.ndarray, truth: TruthLog) -> dict:
        """Border crossings (world truth) against the limit in force at every drive."""
        if truth.empty:
            return {}
        truth_t, distance = truth.t_s, truth.column(DISTANCE)
        out: dict[str, float] = {}
        latencies, leads = [], []
        k = 0
        for border in self.config["borders_m"]:
            # inside the border the most permissive mode left is the one below it
            below = [
                m
                for m, cfg in DEFAULT_MODES.items()
                if cfg.authorised and cfg.distance_m.lo < border
            ]
            limit = DEFAULT_MODES[max(below)].speed_mm_s.hi
            acting = [
                tc for tc, d in crossings(truth_t, distance, border + self.allowance_m) if d == "in"
            ]
            for t_cross, direction in crossings(truth_t, distance, border):
                if direction != "in" or t_cross > t[-1]:
                    continue  # only crossings inside the run
                t_acting = max((tc for tc in acting if tc <= t_cross), default=t_cross)
                name = f"cross{k}_{border:.2f}m".replace(".", "_")
                k += 1
                after = np.flatnonzero((t >= t_acting) & (in_force <= limit))
                if not len(after):
                    out[f"{name}_latency_ms"] = -1.0  # never in force
                    continue
                t_force = float(t[after[0]])
                out[f"{name}_latency_ms"] = latency = round((t_force - t_acting) * 1000, 1)
                out[f"{name}_lead_ms"] = lead = round((t_cross - t_force) * 1000, 1)
                latencies.append(latency)
                leads.append(lead)
        out["border_crossings"] = k
        out["limit_latency_ms_max"] = max(latencies, default=0.0)
        out["limit_lead_ms_min"] = min(leads, default=0.0)
        return out

    def _contact(self, data: np.ndarray) -> dict:
        """The contact's energy density e_A = (1/A) integral F ds from first contact to the
        deepest point (the stage's displacement along the push), and the head-force class."""
        force = data["contact_force_n"]
        touching = np.flatnonzero(force > 0.5)
        if not len(touching):
            return {
                "contact_energy_density_j_cm2": 0.0,
                "contact_injury_risk": 0,
                "contact_energy_density_study_area_j_cm2": 0.0,
                "contact_injury_risk_study_area": 0,
            }
        angle = math.radians(self.config["contact_direction_deg"])
        along = data["x_m"] * math.cos(angle) + data["y_m"] * math.sin(angle)
        first = touching[0]
        window = touching[touching >= first]
        deepest = window[np.argmax(along[window] - along[first])]
        segment = slice(first, max(deepest, first + 1) + 1)
        work_j = impact.energy_density_j_cm2(force[segment], along[segment] - along[first], 1.0)
        e_a = work_j / self.config["contact_area_cm2"]
        e_study = work_j / self.config["study_area_cm2"]
        return {
            "contact_work_mj": round(work_j * 1e3, 4),
            "contact_energy_density_j_cm2": round(float(e_a), 5),
            "contact_injury_risk": int(bool(impact.injury_check(e_a))),
            "contact_energy_density_study_area_j_cm2": round(float(e_study), 5),
            "contact_injury_risk_study_area": int(bool(impact.injury_check(e_study))),
            "contact_injury_area_cm2": round(work_j / impact.INJURY_ENERGY_DENSITY_J_CM2, 5),
            "contact_depth_mm": round(float(along[deepest] - along[first]) * 1e3, 3),
            "contact_below_no_pain_force": int(force.max() <= impact.NO_PAIN_FORCE_N),
        }

    # --- plot ---------------------------------------------------------------------------
    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import cell_safety_report  # the figures, loaded at plot time

        return cell_safety_report.plots(self, report_dir, truth)
