"""Host program ``manipulator``: the two-link arm on two joint drives in cst (issue 18).

Per cycle the host reads both joint drives' TPDOs (statusword, torque actual, position
and velocity actual), runs ``controllers.manipulator.ManipulatorController`` (the
non-interacting law with the nominal model, optionally the LQ optimal servo per joint)
and writes each drive's target torque 0x6071 (synchronous RPDO 1). The anti-windup
flag of joint j is statusword bit 11 of drive j in that cycle's TPDO: the drive clamped
the torque the host commanded in the previous cycle. The host never compares its
command with a limit of its own.

``[program]``: ``nodes`` (joint 1, joint 2), ``servo`` (on/off), ``anti_windup`` (the
integrator hold on bit 11), ``design`` (``table_loop``: reading B, the default, the LQ
design on the table's alpha0, alpha1, lambda loop; ``double_integrator``: reading A, the
source's printed gains, run on its own loop alpha = 0, lambda = 1; docs/manipulator.md),
``reference`` (``ramp`` or ``step``) to ``target_rad`` from the angles the encoders give
at set-up, starting at ``start_s``, ramps at ``slope_rad_s`` per joint,
``model_payload_kg`` (the payload the controller's nominal model assumes: 0, no load),
``max_torque_nm`` (written to 0x6072 of both drives; 0: leave the drives' own) and
``alpha0``, ``alpha1``, ``lambda`` (the non-interacting law's, 0: the design's; the
servo gains stay the design's: the sensitivity re-simulation varies them).

Report files: ``manipulator.png`` (references, theta_d and angles; torques with the
limit 0x6072 and where bit 11 was set) and ``manipulator_samples.csv`` (per cycle:
t_s, r, theta_d, theta, commanded and applied torque per joint, bit 11).

Metrics (``metrics.json``), per joint j = 1, 2 from what the host received:

- ``joint<j>.tracking_rms_rad``, ``joint<j>.tracking_max_rad``: theta_d - theta, theta_d
  the reference model's response to the reference (what the servo tracks; without the
  servo the host steps the same reference model alongside), from ``start_s`` to the end;
- ``joint<j>.final_error_rad``: target - theta at the last cycle;
- ``joint<j>.overshoot_pct``: the largest excursion past the target, percent of the move
  (0 for a joint that does not move);
- ``joint<j>.settling_s``: from the reference's arrival at the target until
  |target - theta| stays within 2 % of the move (``SETTLING_BAND``) (the run's remaining
  time if it never does);
- ``joint<j>.peak_torque_nm`` (torque actual 0x6077, what the drive applied),
  ``joint<j>.peak_command_nm`` (what the host commanded), ``joint<j>.max_torque_nm``
  (0x6072 as read at configuration), ``joint<j>.saturation_s`` (time with bit 11 set),
  ``joint<j>.integrator_held_s`` (time the servo's integrator was held);
- ``joint<j>.follows``: 1 when tracking_max_rad <= ``FOLLOW_TOLERANCE_RAD`` (0.05 rad)
  and |final_error_rad| <= ``FOLLOW_FINAL_RAD`` (0.01 rad), else 0;
- with the world's truth: ``truth.joint<j>.tracking_max_rad`` (theta_d against the arm's
  real angle) and ``truth.encoder_error_max_rad`` (encoder against the real angle);
- ``bus_frames_per_cycle``, ``bus_bits_per_cycle``, ``bus_load_pct``.
- ``tracking_window_samples``: 0, and none of the joint metrics, for a run that ends
  before ``start_s`` (nothing to judge yet).

With ``compare_designs`` (the decision between the two readings of the source's
servo design, docs/manipulator.md), per reading R = A, B: ``design.R.k_b``,
``design.R.k_i``, ``design.R.k_f`` (the LQ gains, computed), ``design.R.poles``
([re, im] of the continuous closed loop on the loop the design is for, the reference
model's pair included), ``design.R.discrete_max_abs_z`` (the sampled loop at the
cycle period); and its behaviour on the scenario's references, from
``controllers.manipulator_twin`` (the bus loop's timing on the controller's model
carrying ``compare_payload_kg``; unquantised, no torque limit):
``design.R.twin.joint<j>.tracking_max_rad``, ``.tracking_rms_rad``,
``.final_error_rad``, ``.peak_torque_nm``. ``design.in_use`` names the reading on the
bus (its bus figures are the joint metrics above: the twin of the same reading next
to them says how far the twin is to be trusted); ``design.printed_on_table_loop
.discrete_max_abs_z``: the source's printed gains on reading B's loop (> 1: unstable).
The report adds ``manipulator_designs.png``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from drivers.joint_drive import JointDriveDriver
from hil.config import REQUIRED, ConfigError, Param
from hil.host import bus_budget
from hil.host.program import HostProgram
from hil.host.truth import TruthLog
from hil.params import node_id

DESIGNS = ("table_loop", "double_integrator")
REFERENCES = ("ramp", "step")
FOLLOW_TOLERANCE_RAD = 0.05
FOLLOW_FINAL_RAD = 0.01
SETTLING_BAND = 0.02

PROGRAM_SCHEMA = {
    "nodes": Param(list, [8, 9], length=2, item=node_id(), doc="joint 1, joint 2 (joint_drive)"),
    "servo": Param(bool, True, doc="the LQ optimal servo on top of the non-interacting law"),
    "anti_windup": Param(bool, True, doc="hold the integrator while statusword bit 11 is set"),
    "design": Param(str, "table_loop", choices=DESIGNS, doc="servo design reading (B, A)"),
    "reference": Param(str, "ramp", choices=REFERENCES),
    "target_rad": Param(
        list, [1.0, 0.5], length=2, item=Param(float, REQUIRED, unit="rad"), doc="per joint"
    ),
    "slope_rad_s": Param(
        list,
        [0.5, 0.25],
        length=2,
        item=Param(float, REQUIRED, 0.0, low_open=True, unit="rad/s"),
        doc="ramp slope per joint",
    ),
    "start_s": Param(float, 0.1, 0.0, unit="s", doc="when the reference leaves the start"),
    "model_payload_kg": Param(float, 0.0, 0.0, 50.0, unit="kg", doc="the controller's model"),
    "max_torque_nm": Param(float, 0.0, 0.0, unit="N*m", doc="0x6072 of both (0: leave it)"),
    "alpha0": Param(float, 0.0, 0.0, unit="1/s^2", doc="non-interacting law (0: the design's)"),
    "alpha1": Param(float, 0.0, 0.0, unit="1/s", doc="non-interacting law (0: the design's)"),
    "lambda": Param(float, 0.0, 0.0, unit="1/s^2", doc="non-interacting law (0: the design's)"),
    "compare_designs": Param(
        bool, False, doc="both servo readings side by side in metrics and report (a twin)"
    ),
    "compare_payload_kg": Param(
        float, 0.0, 0.0, 50.0, unit="kg", doc="the payload the comparison's twin arm carries"
    ),
}
READINGS = {"double_integrator": "A", "table_loop": "B"}


class Sample(NamedTuple):
    t_s: float
    reference: tuple[float, float]
    theta_d: tuple[float, float]
    theta: tuple[float, float]
    omega: tuple[float, float]
    command_nm: tuple[float, float]
    torque_nm: tuple[float, float]
    limit: tuple[bool, bool]
    held: tuple[bool, bool]


class ManipulatorProgram(HostProgram):
    kind = "manipulator"
    PARAMS = PROGRAM_SCHEMA

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super().parse(file, data, cell)
        drives = sorted(d.node_id for d in cell.devices if d.kind == "joint_drive")
        nodes = config["nodes"]
        if len(set(nodes)) != 2 or any(n not in drives for n in nodes):
            raise ConfigError(
                file, "program.nodes", f"two different joint_drive nodes of the cell ({drives})"
            )
        if not config["servo"] and config["design"] != "table_loop":
            raise ConfigError(
                file,
                "program.design",
                "without the servo only the table loop (alpha0, alpha1, lambda) is defined: "
                'design = "table_loop"',
            )
        if config["compare_designs"] and not config["servo"]:
            raise ConfigError(
                file, "program.compare_designs", "compares the servo designs: needs servo = true"
            )
        return config

    def __init__(self, config: dict, network, loop):
        super().__init__(config, network, loop)
        self.nodes = list(config["nodes"])
        self.drivers = [JointDriveDriver(network, node) for node in self.nodes]
        #: one plain tuple per cycle, Sample's fields in order (``samples`` names them)
        self._rows: list[tuple] = []
        self._samples: list[Sample] = []
        self._ramps: tuple = ()
        self.controller = None
        self.reference_models = None
        self.start_rad = (0.0, 0.0)
        self.budget = None

    # --- set-up -------------------------------------------------------------------------
    def setup(self) -> None:
        from controllers import manipulator as m  # scipy: only when used

        c = self.config
        limit = c["max_torque_nm"] or None
        for driver in self.drivers:
            tpdo_ids = driver.configure(cycle_us=self.loop.period_us, max_torque_nm=limit)
            driver.start()
            self.loop.add_driver(driver, tpdo_ids)
        # the absolute encoders: where the arm stands before anything moves
        self.start_rad = tuple(d.node.sdo[0x6064].raw * d.rad_per_count for d in self.drivers)
        for driver in self.drivers:
            driver.enable()
        period_s = self.loop.period_us * 1e-6
        design = (
            m.design_table_loop() if c["design"] == "table_loop" else m.design_double_integrator()
        )
        self.controller = m.ManipulatorController(
            model=m.ArmModel(payload_kg=c["model_payload_kg"]),
            design=design,
            period_s=period_s,
            servo=c["servo"],
            alpha0=c["alpha0"] or None,
            alpha1=c["alpha1"] or None,
            lam=c["lambda"] or None,
        )
        self.controller.reset(self.start_rad)
        # the reference model the servo tracks, stepped alongside for the metrics
        # (integrator held: only its theta_d, omega_d are used)
        self.reference_models = [m.JointServo(design, period_s) for _ in range(2)]
        for model, start in zip(self.reference_models, self.start_rad):
            model.reset(start)
        # per joint: (start, target, slope, span) for reference()
        self._ramps = tuple(
            (start, target, slope, target - start)
            for start, target, slope in zip(self.start_rad, c["target_rad"], c["slope_rad_s"])
        )
        self.budget = bus_budget.cycle_budget(self.drivers, self.loop.period_us)
        bus_budget.warn_if_over_budget(self.budget, "manipulator", "Use a longer cycle_us")

    # --- reference ---------------------------------------------------------------------
    def reference(self, t_s: float) -> tuple[float, float]:
        c = self.config
        start_s = c["start_s"]
        ramps = self._ramps or tuple(
            (start, target, slope, target - start)
            for start, target, slope in zip(self.start_rad, c["target_rad"], c["slope_rad_s"])
        )
        if t_s < start_s:
            return ramps[0][0], ramps[1][0]
        if c["reference"] == "step":
            return ramps[0][1], ramps[1][1]
        values = []
        for start, target, slope, span in ramps:
            travelled = slope * (t_s - start_s)
            values.append(
                target if travelled >= abs(span) else start + math.copysign(travelled, span)
            )
        return values[0], values[1]

    def arrival_s(self, joint: int) -> float:
        """When the reference reaches the target."""
        c = self.config
        if c["reference"] == "step":
            return c["start_s"]
        span = abs(c["target_rad"][joint] - self.start_rad[joint])
        return c["start_s"] + span / c["slope_rad_s"][joint]

    # --- cycle -------------------------------------------------------------------------
    def update(self, t_s: float) -> None:
        d1, d2 = self.drivers
        theta = (d1.angle_rad, d2.angle_rad)
        omega = (d1.velocity_rad_s, d2.velocity_rad_s)
        limit = (d1.limit_active, d2.limit_active)
        controller = self.controller
        if self.config["anti_windup"]:
            hold = limit
            held = (limit[0] and controller.servo_on, limit[1] and controller.servo_on)
        else:
            hold = held = (False, False)
        r = self.reference(t_s)
        m1, m2 = self.reference_models
        theta_d = (m1.theta_d, m2.theta_d)
        m1.advance_reference(r[0])
        m2.advance_reference(r[1])
        tau = controller.update(theta, omega, r, hold)
        if not (d1.fault or d2.fault):
            d1.command_torque(tau[0])
            d2.command_torque(tau[1])
        self._rows.append(
            (t_s, r, theta_d, theta, omega, tau, (d1.torque_nm, d2.torque_nm), limit, held)
        )

    @property
    def samples(self) -> list[Sample]:
        """Every cycle's :class:`Sample` (named from the rows ``update`` keeps)."""
        rows, samples = self._rows, self._samples
        if len(samples) != len(rows):
            samples.extend(Sample._make(row) for row in rows[len(samples) :])
        return samples

    def host_values(self) -> dict[str, float]:
        if not self._rows:
            return {}
        s = Sample._make(self._rows[-1])
        values = {}
        for j, node in enumerate(self.nodes):
            values[f"node{node}.theta_rad"] = s.theta[j]
            values[f"node{node}.theta_d_rad"] = s.theta_d[j]
            values[f"node{node}.command_nm"] = s.command_nm[j]
            values[f"node{node}.limit"] = float(s.limit[j])
        return values

    # --- metrics ---------------------------------------------------------------------------
    def _columns(self):
        s = self.samples
        t = np.array([x.t_s for x in s])
        col = lambda name: np.array([getattr(x, name) for x in s], dtype=float)  # noqa: E731
        return t, {
            name: col(name)
            for name in ("reference", "theta_d", "theta", "command_nm", "torque_nm", "limit")
        } | {"held": col("held")}

    def metrics(self, truth: TruthLog | None = None) -> dict:
        metrics = {} if self.budget is None else bus_budget.budget_metrics(self.budget)
        if not self.samples:
            return metrics
        period_s = self.loop.period_us * 1e-6
        t, cols = self._columns()
        window = t >= self.config["start_s"]
        if not window.any():  # the run ended before start_s: nothing to judge yet
            metrics["tracking_window_samples"] = 0
            return metrics
        theta = cols["theta"]
        for j in range(2):
            name = f"joint{j + 1}"
            target = self.config["target_rad"][j]
            move = target - self.start_rad[j]
            error = (cols["theta_d"][:, j] - theta[:, j])[window]
            final = target - theta[-1, j]
            past = (theta[:, j] - target) * (1.0 if move >= 0 else -1.0)
            overshoot = max(0.0, float(past.max())) / abs(move) * 100 if move else 0.0
            arrival = self.arrival_s(j)
            after = t >= arrival
            outside = np.nonzero(
                after & (np.abs(target - theta[:, j]) > SETTLING_BAND * max(abs(move), 1e-9))
            )[0]
            settled_at = t[outside[-1]] + period_s if outside.size else arrival
            tracking_max = float(np.abs(error).max())
            metrics.update(
                {
                    f"{name}.tracking_rms_rad": round(float(np.sqrt(np.mean(error**2))), 6),
                    f"{name}.tracking_max_rad": round(tracking_max, 6),
                    f"{name}.final_error_rad": round(float(final), 6),
                    f"{name}.overshoot_pct": round(overshoot, 3),
                    f"{name}.settling_s": round(float(max(0.0, settled_at - arrival)), 3),
                    f"{name}.peak_torque_nm": round(
                        float(np.abs(cols["torque_nm"][:, j]).max()), 3
                    ),
                    f"{name}.peak_command_nm": round(
                        float(np.abs(cols["command_nm"][:, j]).max()), 3
                    ),
                    f"{name}.max_torque_nm": round(self.drivers[j].max_torque_nm, 3),
                    f"{name}.saturation_s": round(float(cols["limit"][:, j].sum()) * period_s, 3),
                    f"{name}.integrator_held_s": round(
                        float(cols["held"][:, j].sum()) * period_s, 3
                    ),
                    f"{name}.follows": int(
                        tracking_max <= FOLLOW_TOLERANCE_RAD and abs(final) <= FOLLOW_FINAL_RAD
                    ),
                }
            )
        if truth is not None and not truth.empty:
            real = truth.vector_at("arm.theta_rad", 2, t)
            for j in range(2):
                gap = (cols["theta_d"][:, j] - real[:, j])[window]
                metrics[f"truth.joint{j + 1}.tracking_max_rad"] = round(float(np.abs(gap).max()), 6)
            metrics["truth.encoder_error_max_rad"] = float(
                f"{float(np.abs(theta - real).max()):.3e}"
            )
        if self.config["compare_designs"] and self.config["servo"]:
            metrics.update(self.design_comparison()["metrics"])
        return metrics

    def design_comparison(self) -> dict:
        """Both readings' gains, poles and twin runs (``compare_designs``); cached."""
        if getattr(self, "_comparison", None) is not None:
            return self._comparison
        from controllers import manipulator as m
        from controllers.manipulator_twin import run_twin

        c = self.config
        period_s = self.loop.period_us * 1e-6
        duration_s = len(self.samples) * period_s
        out = {"metrics": {"design.in_use": READINGS[c["design"]]}, "twins": {}}
        metrics = out["metrics"]
        for name, design in (
            ("A", m.design_double_integrator()),
            ("B", m.design_table_loop()),
        ):
            key = f"design.{name}"
            metrics[f"{key}.k_b"] = [round(v, 4) for v in design.k_b]
            metrics[f"{key}.k_i"] = round(design.k_i, 4)
            metrics[f"{key}.k_f"] = [round(v, 4) for v in design.k_f]
            metrics[f"{key}.poles"] = [[round(p.real, 3), round(p.imag, 3)] for p in design.poles]
            z = m.discrete_closed_loop_poles(design, period_s)
            metrics[f"{key}.discrete_max_abs_z"] = round(max(abs(p) for p in z), 6)
            twin = run_twin(
                design,
                self.reference,
                self.start_rad,
                duration_s,
                period_s,
                model_payload_kg=c["model_payload_kg"],
                plant_payload_kg=c["compare_payload_kg"],
            )
            out["twins"][name] = twin
            window = twin.t_s >= c["start_s"]
            for j in range(2):
                error = (twin.theta_d[:, j] - twin.theta[:, j])[window]
                jk = f"{key}.twin.joint{j + 1}"
                metrics[f"{jk}.tracking_max_rad"] = round(float(np.abs(error).max()), 6)
                metrics[f"{jk}.tracking_rms_rad"] = round(float(np.sqrt(np.mean(error**2))), 6)
                metrics[f"{jk}.final_error_rad"] = round(
                    float(c["target_rad"][j] - twin.theta[-1, j]), 6
                )
                metrics[f"{jk}.peak_torque_nm"] = round(
                    float(np.abs(twin.torque_nm[:, j]).max()), 3
                )
        printed = m.discrete_closed_loop_poles(
            m.printed_design(), period_s, alpha0=m.ALPHA0, alpha1=m.ALPHA1, lam=m.LAMBDA
        )
        metrics["design.printed_on_table_loop.discrete_max_abs_z"] = round(
            max(abs(p) for p in printed), 4
        )
        self._comparison = out
        return out

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import manipulator_report  # the figures, loaded at plot time

        return manipulator_report.plots(self, report_dir, truth)

    @staticmethod
    def _write_samples(path: Path, t, cols) -> Path:
        names = ("reference", "theta_d", "theta", "command_nm", "torque_nm", "limit")
        header = ["t_s"] + [f"{n}.{j}" for n in names for j in (1, 2)]
        table = np.column_stack([t] + [cols[n][:, j] for n in names for j in (0, 1)])
        np.savetxt(path, table, delimiter=",", header=",".join(header), comments="", fmt="%.17g")
        return path
