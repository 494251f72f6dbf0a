"""Host program ``ft_redundancy``: fault-tolerant force/torque from nine redundant channels.

Over the bus only: each cycle the host reads the DAQ's process values (node
16, CiA 404 0x7130 in TPDOs 1-3) and runs ``controllers.ft_redundancy``:

0. commissioning: with the sensors' data-sheet sensitivities in the
   scenario (``[world] sensitivities_mv``) the DAQ's scaling 0x6122 is set
   by SDO; without them the calibration absorbs each channel's gain;
1. autozero (SDO 0x6125) at the ``autozero_s`` times (the unloaded rig, and
   after tilting it);
2. calibration: during each load of the scenario's schedule marked
   ``calibration = true`` (the weights the experimenter hangs on: what they
   know of each, in the sensor frame, is taken from the scenario file when it
   is parsed), the mean of the channels over the second half of the load is
   one column of F_a^d, the load one column of Γ_a; after the last one,
   T^inv = F_a^d Γ_a^+ (a rank-deficient or ill-conditioned set is refused:
   the run says so and stops estimating). ``planar``: the sensors are ideal,
   and the geometric T the experimenter knows (``[program] t_matrix``, 3x6) is
   exact there;
3. threshold: the largest fault statistic over the fault-free
   ``noise_window`` × ``threshold_margin`` (the source's rule), or
   ``threshold`` if given;
4. from then on, per cycle: residual, detection, localisation, compensation,
   the wrench estimate (``max_faults`` 1: the source's method; 2: the
   two-fault test).

``recognition_delay_samples`` (default 0) emulates a recogniser that acts
only after a detection persisted that many samples, as the source's did:
until then the raw wrench is used, which is where its impulsive errors at
fault onsets came from (``onset_peak_error_n`` shows them).

``channels`` (1-based DAQ channels) and ``geometry`` (``shell``: 9 channels,
6-D wrench; ``planar``: 6 channels, [F_x, F_y, M_θ]) say what the estimator
sees. The DAQ's own diagnosis (status: open circuit) is recorded but not
used, as in the source: the redundancy alone finds the faults.

Metrics (``metrics.json``), against the wrench applied to the rig (the world's
recorded truth ``applied_wrench.*``; left out without it; forces in N). Both
forms of the source's eq. (12) run on every sample: the configured one
(``normalisation``, default "exact") feeds the estimate and ``host_values``; the
other is computed beside it for the report only
(``FaultTolerantEstimator.wrench_in_form``: detection and the chosen channels
are the same in both, only a single channel's correction differs).

- ``calibration_loads``, ``calibration_condition``, ``threshold``;
  ``isolability_max_cos`` (largest |cos| between two residual directions q_j),
  ``isolability_confusable_pairs`` (single faults that may be taken for each
  other) and ``isolability_separable_pairs`` (channel pairs the two-fault
  test can isolate);
- ``fault_free.rms_error_raw_n`` / ``fault_free.rms_error_n`` (force error norm,
  raw T·F^d and estimate, outside fault windows) and ``false_alarm_samples``;
- per fault window ``<name>.`` (``hil.host.programs.ft_windows``): ``start_s``,
  ``end_s``; ``detected`` (1/0: the faulted channels were flagged at least
  once), ``localised`` (1/0: the channel set flagged most often is the faulty
  one), ``detection_rate_pct`` (samples flagging every faulted channel),
  ``isolated_pct`` (samples flagging exactly them), ``false_flag_pct``
  (samples flagging a channel that is not faulty), ``latency_samples`` (first
  sample flagging the faulted channels after onset; 0 = the first faulty
  sample, -1 = never); ``observable_pct`` (samples in which the fault alone,
  reading minus the fault-free reading the calibration predicts, would trip
  the detector) and ``detected_when_observable_pct``: a fault smaller than
  the detector's floor is no fault to see; ``doubtful_pct`` (samples the
  estimator marked ambiguous or unexplained: an honest "do not trust this
  sample") and ``rms_error_trusted_n`` (the estimate's error over the
  others); ``rms_error_raw_n``, ``rms_error_n``, ``rms_error_<other form>_n``,
  ``max_error_n``, ``onset_peak_error_n`` (largest estimate error in the first
  20 samples: impulsive errors from late recognition show here),
  ``worse_than_raw_pct`` (samples whose estimate error exceeds the raw sum's
  by more than the threshold); per faulted channel ``ch<k>.fault_rms_n`` (the
  fault's size), ``ch<k>.floor_n`` (threshold / |q_j|: the smallest single
  fault the test sees) and, with the world's ``true_forces_n`` truth,
  ``ch<k>.true_min_n`` / ``ch<k>.true_max_n``; for two-channel windows
  ``pair_cos``, ``pair_overlap`` and ``pair_separable`` (the isolability
  report's verdict on that pair);
- ``faults.windows``, ``faults.detected_windows``, ``faults.localised_windows``,
  ``faults.rms_error_mean_n`` and ``faults.rms_error_worst_n`` over the windows;
  ``faults.worse_than_raw_windows``: windows whose estimate is worse than the
  raw sum in at least 1 % of their samples, each listed as
  ``faults.worse_than_raw.<name>.rms_error_n`` / ``.rms_error_raw_n`` /
  ``.samples_pct``;
- ``eq12.<form>.fault_free_rms_error_n``, ``eq12.<form>.faults_rms_error_mean_n``
  and ``eq12.<form>.faults_rms_error_worst_n`` for both forms ("exact",
  "source") side by side;
- ``bus_frames_per_cycle``, ``bus_bits_per_cycle``, ``bus_load_pct``.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from controllers import ft_redundancy as ftr
from drivers.pd3_daq import Pd3DaqDriver
from hil.host import bus_budget
from hil.host.program import HostProgram
from hil.host.programs import ft_windows
from hil.host.truth import TruthLog
from hil.config import REQUIRED, ConfigError, Param
from hil.params import node_id

log = logging.getLogger("hil")

PROGRAM_SCHEMA = {
    "node": node_id(16),
    "geometry": Param(str, "shell", choices=("shell", "planar")),
    "channels": Param(
        list,
        [1, 2, 3, 4, 5, 6, 7, 8, 9],
        item=Param(int, REQUIRED, 1, 9),
        doc="DAQ channels: 9 (shell) or 6 (planar)",
    ),
    "autozero_s": Param(list, [0.0], item=Param(float, REQUIRED, 0.0, unit="s")),
    "noise_window": Param(
        list, [], length=(0, 2), item=Param(float, REQUIRED, 0.0, unit="s"), doc="[from_s, to_s]"
    ),
    "threshold_margin": Param(float, 1.2, 0.0, low_open=True),
    "threshold": Param(float, 0.0, 0.0, doc="0: from the noise window"),
    "max_faults": Param(int, 1, choices=(1, 2)),
    "recognition_delay_samples": Param(int, 0, 0, 10_000),
    "normalisation": Param(str, "exact", choices=("exact", "source")),
    "t_matrix": Param(
        list,
        [],
        length=(0, 3),
        item=Param(list, REQUIRED, length=6),
        doc="planar: the geometric T (3x6: F_x, F_y, M_θ from six channels)",
    ),
}
#: the cells this program runs on: the F/T worlds (``hil.worlds.ft``)
FT_WORLDS = ("ft_shell", "ft_planar")
#: the truth this program reads (``hil.worlds.ft``: the wrench applied to the rig)
APPLIED_WRENCH = "applied_wrench"
#: and the sensors' true channel forces (N, DAQ channels 1..9), for the fault sizes
TRUE_FORCES = "true_forces_n"


class FtRedundancyProgram(HostProgram):
    kind = "ft_redundancy"
    PARAMS = PROGRAM_SCHEMA
    TABLES = ("program",)

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super().parse(file, data, cell)
        daqs = sorted(d.node_id for d in cell.devices if d.kind == "pd3_daq")
        if config["node"] not in daqs:
            raise ConfigError(
                file, "program.node", f"node {config['node']} is not a pd3_daq of the cell ({daqs})"
            )
        if cell.world not in FT_WORLDS:
            raise ConfigError(
                file, "cell.world", f"ft_redundancy needs an F/T world ({', '.join(FT_WORLDS)})"
            )
        expected = 9 if config["geometry"] == "shell" else 6
        channels = config["channels"]
        if len(channels) != expected or any(not 1 <= ch <= 9 for ch in channels):
            raise ConfigError(
                file,
                "program.channels",
                f"{expected} DAQ channels 1..9 for geometry {config['geometry']!r}",
            )
        window = config["noise_window"]
        if config["threshold"] <= 0 and not (len(window) == 2 and window[0] < window[1]):
            raise ConfigError(
                file,
                "program.noise_window",
                "[from_s, to_s] of a fault-free stretch, or give a threshold",
            )
        if config["geometry"] == "planar" and len(config["t_matrix"]) != 3:
            raise ConfigError(
                file, "program.t_matrix", 'geometry "planar" needs the geometric T: 3 rows of 6'
            )
        schedule = cell.world_params  # the scenario file's [world] table, as parsed
        config["sensitivities_mv"] = list(schedule.get("sensitivities_mv", []))
        config["calibration_loads"] = calibration_loads(schedule)
        config["faults"] = [
            {k: fault[k] for k in ("name", "channel", "t_s", "until_s")}
            for fault in schedule.get("fault", [])
        ]
        count = len(config["calibration_loads"])
        if config["geometry"] == "shell" and count < 6:
            raise ConfigError(
                file,
                "world.load",
                f"at least 6 loads with calibration = true are needed, found {count}",
            )
        return config

    def __init__(self, config: dict, network, loop):
        super().__init__(config, network, loop)
        self.driver = Pd3DaqDriver(network, config["node"])
        self.index = [ch - 1 for ch in config["channels"]]
        self.planar = config["geometry"] == "planar"
        self.wrench_size = 3 if self.planar else 6
        self.budget = None  # the cyclic traffic on the bus, once set up
        self.calibration = None
        self.estimator = None
        self.calibration_error = ""
        self.threshold = config["threshold"]
        self._some_channels = self.index != list(range(9))  # else the DAQ's order as it is
        #: per cycle (arrays made from them at the end): time, the channel forces, the raw
        #: and estimated wrenches (NaN until armed), the flagged channels, doubtful or not
        self.t: list[float] = []
        self.channels: list[tuple[float, ...]] = []
        self.raw: list[np.ndarray] = []
        self.estimates: list[np.ndarray] = []
        self._unarmed = np.full(self.wrench_size, np.nan)  # one array, never written
        # the other eq. (12) form on the same samples, host-side for the report only
        self.other_form = "source" if config["normalisation"] == "exact" else "exact"
        self.other_estimates: list[np.ndarray] = []
        self.flags: list[tuple] = []
        self.doubtful: list[bool] = []  # the estimator could not tell which channels
        self._zeros = sorted(config["autozero_s"])
        self._persisted = 0  # consecutive samples with a detection

    @property
    def force_torque(self):
        """This array's wrench through the common force/torque interface."""
        from hil.host.force_torque import EstimatedWrench

        return EstimatedWrench(self)

    def setup(self) -> None:
        tpdo_ids = self.driver.configure(cycle_us=self.loop.period_us)
        self.budget = bus_budget.cycle_budget([self.driver], self.loop.period_us)
        bus_budget.warn_if_over_budget(self.budget, "ft_redundancy", "Use a longer cycle_us")
        for channel, mv in enumerate(self.config["sensitivities_mv"]):
            self.driver.set_sensitivity(channel, mv)  # commissioning from the data sheets
        self.driver.start()
        self.loop.add_driver(self.driver, tpdo_ids)

    # --- per cycle ---------------------------------------------------------------------
    def update(self, t_s: float) -> None:
        while self._zeros and t_s >= self._zeros[0]:
            self._zeros.pop(0)
            self.driver.autozero()
        forces = self.driver.forces_list()
        if self._some_channels:
            forces = [forces[i] for i in self.index]
        self.t.append(t_s)
        self.channels.append(tuple(forces))  # floats only: the collector untracks it
        if self.estimator is None:
            if self.calibration is None and not self.calibration_error:
                self._maybe_calibrate(t_s)
            if self.calibration is not None:
                self._maybe_arm(t_s)
        if self.estimator is None:
            self.raw.append(self._unarmed)
            self.estimates.append(self._unarmed)
            self.other_estimates.append(self._unarmed)
            self.flags.append(())
            self.doubtful.append(False)
            return
        estimate = self.estimator.step(forces)
        self._persisted = self._persisted + 1 if estimate.faulty else 0
        recognised = self._persisted > self.config["recognition_delay_samples"]
        self.raw.append(estimate.raw_wrench)
        if estimate.faulty and not recognised:  # a delayed recogniser still trusts the raw sum
            self.estimates.append(estimate.raw_wrench)
            self.other_estimates.append(estimate.raw_wrench)
            self.flags.append(())
            self.doubtful.append(False)
            return
        self.estimates.append(estimate.wrench)
        self.other_estimates.append(
            self.estimator.wrench_in_form(forces, estimate, self.other_form)
        )
        self.flags.append(estimate.faulty)
        self.doubtful.append(bool(estimate.ambiguous or estimate.unexplained))

    def _maybe_calibrate(self, t_s: float) -> None:
        if self.planar:
            self._calibrate_planar()
            return
        loads = self.config["calibration_loads"]
        if t_s < max(load["until_s"] for load in loads):
            return
        t = np.asarray(self.t)
        channels = np.asarray(self.channels)
        columns, wrenches = [], []
        for load in loads:
            keep = (t >= 0.5 * (load["t_s"] + load["until_s"])) & (t < load["until_s"])
            columns.append(channels[keep].mean(axis=0))
            wrenches.append(np.asarray(load["wrench"], dtype=float))
        try:
            self.calibration = ftr.calibrate(np.array(columns).T, np.array(wrenches).T)
        except ftr.CalibrationError as err:
            self.calibration_error = str(err)
            log.warning("ft_redundancy: calibration refused: %s", err)

    def _calibrate_planar(self) -> None:
        """The planar simulation's sensors are ideal: the geometric T^inv is exact there."""
        t_matrix = np.asarray(self.config["t_matrix"], dtype=float)
        self.calibration = ftr.calibration_from_t_inv(np.linalg.pinv(t_matrix))

    def _maybe_arm(self, t_s: float) -> None:
        window = self.config["noise_window"]
        if self.threshold <= 0:
            if t_s < window[1]:
                return
            t = np.asarray(self.t)
            keep = (t >= window[0]) & (t < window[1])
            samples = np.asarray(self.channels)[keep].T
            self.threshold = ftr.noise_threshold(
                self.calibration, samples, margin=self.config["threshold_margin"]
            )
            energy = ftr.energy_threshold(
                self.calibration, samples, margin=self.config["threshold_margin"] ** 2
            )
        else:
            energy = self.threshold**2  # a fixed threshold (N) bounds the residual energy
        self.estimator = ftr.FaultTolerantEstimator(
            self.calibration,
            threshold=self.threshold,
            max_faults=self.config["max_faults"],
            normalisation=self.config["normalisation"],
            energy_threshold=energy,
        )

    def host_values(self) -> dict[str, float]:
        values = {
            f"ch{ch}.force_n": float(f) for ch, f in zip(self.config["channels"], self.channels[-1])
        }
        if self.estimates and not np.isnan(self.estimates[-1]).any():
            names = ("fx", "fy", "mz") if self.planar else ("fx", "fy", "fz", "mx", "my", "mz")
            values.update({f"estimate.{n}": float(v) for n, v in zip(names, self.estimates[-1])})
            values["faulty_channels"] = float(len(self.flags[-1]))
        return values

    # --- metrics -------------------------------------------------------------------------
    def _force_errors(self, wrenches: np.ndarray, truth: np.ndarray) -> np.ndarray:
        k = 2 if self.planar else 3
        return np.linalg.norm(wrenches[:, :k] - truth[:, :k], axis=1)

    def metrics(self, truth: TruthLog) -> dict:
        metrics: dict = {} if self.budget is None else bus_budget.budget_metrics(self.budget)
        if self.calibration is not None:
            metrics["calibration_loads"] = int(self.calibration.loads)
            metrics["calibration_condition"] = round(float(self.calibration.condition_number), 3)
            report = ftr.isolability(self.calibration)
            cos = np.asarray(report["cos"]) - np.eye(len(report["cos"]))
            metrics["isolability_max_cos"] = round(float(cos.max()), 4)
            metrics["isolability_confusable_pairs"] = len(report["confusable_pairs"])
            metrics["isolability_separable_pairs"] = len(report["separable_pairs"])
        if self.calibration_error:
            metrics["calibration_refused"] = 1
        if self.estimator is None:
            return metrics
        metrics["threshold"] = round(float(self.threshold), 5)
        if truth.empty:
            return metrics
        run = self.run_arrays(truth)
        faults = self.config["faults"]
        in_fault = np.zeros(len(run.t), dtype=bool)
        for fault in faults:
            in_fault |= (run.t >= fault["t_s"]) & (run.t < fault["until_s"])
        clean = run.armed & ~in_fault
        if clean.any():
            metrics["fault_free.rms_error_raw_n"] = ft_windows.rms(run.errors["raw"][clean])
            metrics["fault_free.rms_error_n"] = ft_windows.rms(run.errors["estimate"][clean])
            metrics["false_alarm_samples"] = int(
                sum(bool(self.flags[k]) for k in np.nonzero(clean)[0])
            )
            form = self.config["normalisation"]
            for label, key in ((form, "estimate"), (self.other_form, self.other_form)):
                metrics[f"eq12.{label}.fault_free_rms_error_n"] = ft_windows.rms(
                    run.errors[key][clean]
                )
        windows = self.fault_windows(run)
        for name, figures in windows.items():
            metrics.update({f"{name}.{key}": value for key, value in figures.items()})
        metrics.update(ft_windows.headline(windows, self.other_form, self.config["normalisation"]))
        return metrics

    def run_arrays(self, truth: TruthLog) -> ft_windows.RunArrays:
        """The run's log as arrays, with the truth at the host's cycle times."""
        t = np.asarray(self.t)
        applied = truth.vector_at(APPLIED_WRENCH, self.wrench_size, t)
        readings = np.asarray(self.channels)
        true_forces = (
            truth.vector_at(TRUE_FORCES, 9, t) if f"{TRUE_FORCES}.0" in truth.names() else None
        )
        series = {
            "raw": self.raw,
            "estimate": self.estimates,
            self.other_form: self.other_estimates,
        }
        return ft_windows.RunArrays(
            t=t,
            armed=~np.isnan(np.asarray(self.estimates)[:, 0]),
            readings=readings,
            predicted=applied @ np.asarray(self.calibration.t_inv).T,
            true_forces=true_forces,
            flags=self.flags,
            doubtful=np.asarray(self.doubtful, dtype=bool),
            errors={
                label: self._force_errors(np.asarray(values), applied)
                for label, values in series.items()
            },
        )

    def fault_windows(self, run: ft_windows.RunArrays) -> dict[str, dict]:
        """Every scheduled fault window's figures (``ft_windows.window_figures``), by name."""
        position = {ch: i for i, ch in enumerate(self.config["channels"])}
        iso = ftr.isolability(self.calibration, threshold=self.threshold)
        windows = {}
        for name, group in _fault_groups(self.config["faults"]).items():
            start, end = min(f["t_s"] for f in group), max(f["until_s"] for f in group)
            keep = run.armed & (run.t >= start) & (run.t < end)
            if not keep.any():
                continue
            faulty = sorted({position[f["channel"]] for f in group if f["channel"] in position})
            windows[name] = ft_windows.window_figures(
                run,
                (start, end),
                keep,
                faulty,
                self.config["channels"],
                self.estimator,
                iso,
                self.other_form,
            )
        return windows

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import ft_redundancy_report  # the figures, loaded at plot time

        return ft_redundancy_report.plots(self, report_dir, truth)


def calibration_loads(schedule: dict) -> list[dict]:
    """The calibration loads as the experimenter knows them: each ``calibration = true``
    load of the scenario's schedule, with the wrench it puts on the sensor frame ([F; M])
    at the middle of its window (every load hanging then, a world-frame load turned by the
    rig's tilt then)."""
    loads = schedule.get("load", [])
    known = []
    for load in loads:
        if not load["calibration"]:
            continue
        middle = 0.5 * (load["t_s"] + load["until_s"])
        tilt = 0.0
        for t0, degrees in schedule.get("tilt", []):
            if middle >= t0:
                tilt = math.radians(degrees)
        wrench = np.zeros(6)
        for other in loads:
            if other["t_s"] <= middle < other["until_s"]:
                force = np.asarray(other["force_n"], float)
                moment = np.asarray(other["moment_nm"], float)
                if other["frame"] == "world":
                    force, moment = _tilted(force, tilt), _tilted(moment, tilt)
                wrench += np.concatenate([force, moment])
        known.append({"t_s": load["t_s"], "until_s": load["until_s"], "wrench": wrench.tolist()})
    return known


def _tilted(vector: np.ndarray, tilt: float) -> np.ndarray:
    """A world-frame vector in the sensor frame of a rig tilted by ``tilt`` about x."""
    c, s = math.cos(tilt), math.sin(tilt)
    x, y, z = vector.reshape(3).tolist()
    return np.array([x, c * y + s * z, -s * y + c * z])  # R_x(tilt)^T, written out: no BLAS


def _fault_groups(faults: list[dict]) -> dict[str, list[dict]]:
    """Faults by name: two entries with one name are one (simultaneous) fault window."""
    groups: dict[str, list[dict]] = {}
    for fault in faults:
        groups.setdefault(fault["name"], []).append(fault)
    return groups
