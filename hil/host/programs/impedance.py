"""Host program ``impedance``: active impedance on one or two BLDC axes, over the bus.

Each cycle, per axis, the host reads position actual 0x6064 (0.5 µm counts)
and current actual 0x6078 from TPDO 1 and runs the active impedance law of
the source, F = −(Δm·a + Δc·v + Δk·(x − x_rest)), i = F / K_F, with velocity
as counts per cycle and acceleration by differencing
(``controllers.impedance``). The current reference then goes either to the
host's own current loop (``current_loop = "two_dof"`` or ``"pi"``: voltage mode,
the D/A voltage in RPDO 1) or to the drive's (``"drive"``: cyclic synchronous
torque, 0x6071 in RPDO 2). A host-closed loop on two axes does not fit a
400 µs cycle at 1 Mbit/s: the program says so at start-up and names the
configuration that fits (the in-drive loop at a longer cycle).

``[[setpoint]]`` tables change the impedance while running (``t_s``, ``node``:
0 = all axes, ``delta_mass_kg``, ``delta_damping_ns_m``,
``delta_stiffness_n_m``, ``rest_position_m``); the telemetry control input
``<node>.<name>`` does the same live. ``[[window]]`` tables (``name``,
``from_s``, ``to_s``) say where to measure.

Metrics (``metrics.json``), from the positions the host received, for each window the
run covered to its end (a run cut short by ``--duration`` reports the windows it reached):

- one axis, per window ``<name>.``: ``damping_ratio`` and ``natural_frequency_hz``
  identified by a second-order fit (works for a near-critically damped release
  too), ``settling_time_s`` (to within 5 % of the release excursion), each of the
  first two next to its ``theory_`` value for m + Δm, c + Δc, Δk (m, c from
  ``plant_mass_kg``, ``plant_damping_ns_m``: what the experimenter knows of the
  rig), and ``oscillating`` (1/0). While the window oscillates, also
  ``frequency_hz`` and ``decay_ratio`` (ratio of successive peaks) of the free
  response next to ``theory_frequency_hz`` and ``theory_decay_ratio``, and
  ``frequency_error_pct``. A window oscillates when the identified and the
  theory damping ratio are both below 1 and the response has two successive
  maxima each more than 2 % of the release excursion (``OSCILLATION_MIN_RELATIVE``)
  above its equilibrium; otherwise (overdamped, or the second peak lost in the
  A/D noise) there is no oscillation frequency to report, and those five figures
  are left out (the plot annotates ζ and settling time only);
- two axes (x then y), per window: ``axis_ratio`` (major/minor of the traced
  ellipse), ``major_axis_deg`` (from the x axis), ``delta_mass_y_kg``, and with
  the ``xy_rod`` world ``theory_axis_ratio`` (the steady-state ellipse of ideal
  force control on m + Δm, c + Δc, Δk with the rod's stiffness and damping);
- ``bus_frames_per_cycle``, ``bus_bits_per_cycle``, ``bus_load_pct``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drivers.bldc_drive import BldcDriveDriver
from hil.host import bus_budget
from hil.host.program import HostProgram
from hil.host.truth import TruthLog
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.params import node_id
from hil.host.programs import drive_loops
from hil.protocols import bldc_drive_od as od
from hil.protocols import cia402 as p

CURRENT_LOOPS = ("two_dof", "pi", "drive")
PROGRAM_SCHEMA = {
    "nodes": Param(list, [3], length=(1, 2), item=node_id(), doc="one or two bldc_drives"),
    "current_loop": Param(str, "two_dof", choices=CURRENT_LOOPS),
    "pi_kp": Param(float, 3.0, 0.0, unit="V/A"),
    "pi_ki_per_s": Param(float, 800.0, 0.0, unit="1/s"),
    "force_constant_n_a": Param(float, 19.0, 0.0, low_open=True, unit="N/A"),
    "accel_cutoff_hz": Param(float, 0.0, 0.0, unit="Hz", doc="0: no filter"),
    "current_limit_a": Param(float, 3.0, 0.0, low_open=True, unit="A"),
    "motor_inductance_h": Param(float, 0.010, 0.0, low_open=True, unit="H"),
    "motor_resistance_ohm": Param(float, 8.0, 0.0, low_open=True, unit="ohm"),
    "lq_step_a": Param(float, 2.0, 0.0, low_open=True, unit="A"),
    "plant_mass_kg": Param(
        list, [5.8], item=Param(float, REQUIRED, 0.0, low_open=True, unit="kg"), doc="one per node"
    ),
    "plant_damping_ns_m": Param(float, 20.0, 0.0, unit="N*s/m"),
}
IMPEDANCE_KEYS = ("delta_mass_kg", "delta_damping_ns_m", "delta_stiffness_n_m", "rest_position_m")
SETPOINT_SCHEMA = {
    "t_s": Param(float, REQUIRED, 0.0, unit="s"),
    "node": Param(int, 0, 0, 127, doc="0: every node"),
    **{key: (float, None) for key in IMPEDANCE_KEYS},
}
ROD_KEYS = ("rod_frequency_hz", "rod_stiffness_n_m", "rod_damping_ns_m", "rod_radius_m")
WINDOW_SCHEMA = {
    "name": (str, REQUIRED),
    "from_s": Param(float, REQUIRED, 0.0, unit="s"),
    "to_s": Param(float, REQUIRED, 0.0, unit="s"),
}


class ImpedanceProgram(HostProgram):
    kind = "impedance"
    PARAMS = PROGRAM_SCHEMA
    TABLES = ("program", "setpoint", "window")

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super().parse(file, data, cell)
        drives = {d.node_id for d in cell.devices if d.kind == "bldc_drive"}
        nodes = config["nodes"]
        if not 1 <= len(nodes) <= 2 or any(n not in drives for n in nodes):
            raise ConfigError(
                file,
                "program.nodes",
                f"one or two bldc_drive nodes of the cell ({sorted(drives)}), got {nodes}",
            )
        if len(config["plant_mass_kg"]) != len(nodes):
            raise ConfigError(file, "program.plant_mass_kg", "one mass per node")
        setpoints = []
        for i, raw in enumerate(data.get("setpoint", [])):
            setpoint = check_table(file, f"setpoint[{i}]", raw, SETPOINT_SCHEMA)
            if setpoint["node"] and setpoint["node"] not in nodes:
                raise ConfigError(file, f"setpoint[{i}].node", f"not one of {nodes} (0 = all)")
            setpoints.append(setpoint)
        config["setpoints"] = sorted(setpoints, key=lambda s: s["t_s"])
        windows = []
        for i, raw in enumerate(data.get("window", [])):
            window = check_table(file, f"window[{i}]", raw, WINDOW_SCHEMA)
            if window["to_s"] <= window["from_s"]:
                raise ConfigError(file, f"window[{i}].to_s", "must be after from_s")
            duration = data.get("scenario", {}).get("duration_s")
            if isinstance(duration, (int, float)) and window["to_s"] > duration:
                raise ConfigError(
                    file,
                    f"window[{i}].to_s",
                    f"{window['to_s']} s is after the run's end (duration_s {duration})",
                )
            windows.append(window)
        config["windows"] = windows
        # the rig's rod as the experimenter knows it, from the scenario's [world] table
        config["rod"] = (
            {key: cell.world_params[key] for key in ROD_KEYS} if cell.world == "xy_rod" else None
        )
        return config

    def __init__(self, config: dict, network, loop):
        from controllers import impedance as imp  # scipy.signal: only when used

        super().__init__(config, network, loop)
        self.nodes = list(config["nodes"])
        self.drivers = [BldcDriveDriver(network, node) for node in self.nodes]
        sample_s = loop.period_us * 1e-6
        self.laws = [
            imp.ActiveImpedance(
                force_constant_n_a=config["force_constant_n_a"],
                sample_s=sample_s,
                counts_per_m=od.COUNTS_PER_M,
                accel_cutoff_hz=config["accel_cutoff_hz"] or None,
                current_limit_a=config["current_limit_a"],
            )
            for _ in self.nodes
        ]
        self.history: list[tuple[dict, float]] = []  # (impedance of each axis, from t_s)
        self._next_setpoint = 0
        self.t: list[float] = []
        self.positions: list[list[float]] = []
        self.references: list[list[float]] = []
        self.controllers = []
        self.budget = None  # the cyclic traffic on the bus, once set up

    # --- set-up -------------------------------------------------------------------------
    def setup(self) -> None:
        c = self.config
        host_loop = c["current_loop"] != "drive"
        mode = od.VOLTAGE_MODE if host_loop else int(p.Mode.CYCLIC_SYNC_TORQUE)
        for driver in self.drivers:
            tpdo_ids = driver.configure(mode, cycle_us=self.loop.period_us)
            driver.start()
            driver.enable()
            self.loop.add_driver(driver, tpdo_ids)
            if host_loop:
                model = drive_loops.host_model(
                    driver, self.loop.period_us, c["motor_inductance_h"], c["motor_resistance_ohm"]
                )
                self.controllers.append(
                    drive_loops.current_controller(
                        "two_dof" if c["current_loop"] == "two_dof" else "pi",
                        model,
                        kp=c["pi_kp"],
                        ki_per_s=c["pi_ki_per_s"],
                        step_a=c["lq_step_a"],
                    )
                )
        self.budget = bus_budget.cycle_budget(self.drivers, self.loop.period_us)
        hint = (
            'What fits: current_loop = "drive" (cyclic synchronous torque) at cycle_us = '
            f"{fitting_cycle_us(self.drivers)}"
            if host_loop
            else "Use a longer cycle_us"
        )
        bus_budget.warn_if_over_budget(self.budget, "impedance", hint)
        self._apply_setpoints(0.0)

    # --- impedance set-points ---------------------------------------------------------------
    def _apply_setpoints(self, t_s: float) -> None:
        setpoints = self.config["setpoints"]
        changed = False
        while self._next_setpoint < len(setpoints) and setpoints[self._next_setpoint]["t_s"] <= t_s:
            s = setpoints[self._next_setpoint]
            self._next_setpoint += 1
            values = {k: s[k] for k in IMPEDANCE_KEYS if s[k] is not None}
            for node, law in zip(self.nodes, self.laws):
                if s["node"] in (0, node):
                    law.set_impedance(**values)
            changed = True
        if changed or not self.history:
            self.history.append(([self._impedance(law) for law in self.laws], t_s))

    @staticmethod
    def _impedance(law) -> dict:
        return {
            "delta_mass_kg": law.delta_mass_kg,
            "delta_damping_ns_m": law.delta_damping_ns_m,
            "delta_stiffness_n_m": law.delta_stiffness_n_m,
        }

    #: live inputs (telemetry ``@control/input``): ``<node>.<key>``
    @property
    def INPUTS(self):
        return tuple(f"{n}.{k}" for n in self.nodes for k in IMPEDANCE_KEYS)

    def set_input(self, name: str, value: float) -> dict:
        node, _, key = name.partition(".")
        if key not in IMPEDANCE_KEYS or not node.isdigit() or int(node) not in self.nodes:
            raise ValueError(f"unknown input {name!r}; accepted: {', '.join(self.INPUTS)}")
        self.laws[self.nodes.index(int(node))].set_impedance(**{key: float(value)})
        self.history.append(([self._impedance(law) for law in self.laws], self.loop.t_s))
        return {"name": name, "value": float(value)}

    # --- cycle -------------------------------------------------------------------------
    def update(self, t_s: float) -> None:
        self._apply_setpoints(t_s)
        host_loop = bool(self.controllers)
        references = []
        for i, (driver, law) in enumerate(zip(self.drivers, self.laws)):
            reference = law.step(driver.position_counts)
            references.append(reference)
            if driver.fault:
                continue
            if host_loop:
                driver.command_voltage(self.controllers[i].step(reference, driver.current_a))
            else:
                driver.command_current(reference)
        self.t.append(t_s)
        self.positions.append([d.position_m for d in self.drivers])
        self.references.append(references)

    def host_values(self) -> dict[str, float]:
        values = {}
        for node, driver, law in zip(self.nodes, self.drivers, self.laws):
            values[f"node{node}.position_m"] = driver.position_m
            values[f"node{node}.current_a"] = driver.current_a
            values[f"node{node}.force_n"] = law.force_n
        return values

    # --- metrics ---------------------------------------------------------------------------
    def _impedance_at(self, t_s: float) -> list[dict]:
        current = self.history[0][0] if self.history else []
        for impedance, since in self.history:
            if since <= t_s:
                current = impedance
        return current

    def _window(self, window: dict):
        t = np.asarray(self.t)
        keep = (t >= window["from_s"]) & (t < window["to_s"])
        return t[keep], np.asarray(self.positions)[keep]

    def metrics(self, truth: TruthLog) -> dict:
        from controllers import impedance as imp  # scipy.signal: only when used

        metrics = {} if self.budget is None else bus_budget.budget_metrics(self.budget)
        masses = self.config["plant_mass_kg"]
        period_s = self.loop.period_us * 1e-6
        ran_to_s = self.t[-1] + period_s if self.t else 0.0
        for window in self.config["windows"]:
            if ran_to_s < window["to_s"] - period_s / 2:
                continue  # a run cut short (--duration) did not cover this window: no figure
            t, x = self._window(window)
            name = window["name"]
            if len(t) < 10:
                continue
            impedance = self._impedance_at(window["from_s"])
            if len(self.nodes) == 1:
                z = impedance[0]
                theory = imp.second_order_response(
                    masses[0] + z["delta_mass_kg"],
                    self.config["plant_damping_ns_m"] + z["delta_damping_ns_m"],
                    z["delta_stiffness_n_m"],
                )
                measured = imp.measured_oscillation(t, x[:, 0])
                identified = imp.identify_second_order(t, x[:, 0])
                settling = settling_time_s(t, x[:, 0])
                metrics.update(
                    {
                        f"{name}.damping_ratio": round(identified["damping_ratio"], 4),
                        f"{name}.theory_damping_ratio": round(theory["damping_ratio"], 4),
                        f"{name}.natural_frequency_hz": round(
                            identified["natural_frequency_hz"], 4
                        ),
                        f"{name}.theory_natural_frequency_hz": round(
                            theory["natural_frequency_hz"], 4
                        ),
                        f"{name}.settling_time_s": round(settling, 3),
                    }
                )
                oscillating = oscillates(
                    measured, x[0, 0], identified["damping_ratio"], theory["damping_ratio"]
                )
                metrics[f"{name}.oscillating"] = int(oscillating)
                if oscillating:
                    f_meas, f_theory = measured["frequency_hz"], theory["damped_frequency_hz"]
                    metrics.update(
                        {
                            f"{name}.frequency_hz": round(f_meas, 4),
                            f"{name}.decay_ratio": round(measured["decay_ratio"], 4),
                            f"{name}.theory_frequency_hz": round(f_theory, 4),
                            f"{name}.theory_decay_ratio": round(theory["decay_ratio"], 4),
                            f"{name}.frequency_error_pct": round((f_meas / f_theory - 1) * 100, 2),
                        }
                    )
            else:
                ratio, angle = imp.ellipse_axes(x[:, 0], x[:, 1])
                metrics.update(
                    {
                        f"{name}.axis_ratio": round(ratio, 4),
                        f"{name}.major_axis_deg": round(angle, 2),
                        f"{name}.delta_mass_y_kg": round(impedance[1]["delta_mass_kg"], 3),
                    }
                )
                if self.config["rod"] is not None:
                    metrics[f"{name}.theory_axis_ratio"] = round(self._rod_theory(impedance), 4)
        return metrics

    def _rod_theory(self, impedance: list[dict]) -> float:
        """Axis ratio of the steady-state trace for ideal force control: each axis is
        (m + Δm) x'' + (c + Δc + c_rod) x' + (Δk + k_rod) x = k_rod p + c_rod p'."""
        from controllers import impedance as imp

        rod = self.config["rod"]
        omega = 2 * np.pi * rod["rod_frequency_hz"]
        k_rod, c_rod, radius = (
            rod["rod_stiffness_n_m"],
            rod["rod_damping_ns_m"],
            rod["rod_radius_m"],
        )
        responses = []
        for mass, z in zip(self.config["plant_mass_kg"], impedance):
            m = mass + z["delta_mass_kg"]
            c = self.config["plant_damping_ns_m"] + z["delta_damping_ns_m"] + c_rod
            k = z["delta_stiffness_n_m"] + k_rod
            responses.append((k_rod + 1j * omega * c_rod) / (k - m * omega**2 + 1j * omega * c))
        phase = np.linspace(0, 2 * np.pi, 721)[:-1]
        end = radius * np.exp(1j * phase)  # x = Re, y = Im of the rod end's circle
        x = np.real(responses[0] * end)
        y = np.real(responses[1] * -1j * end)  # y(t) = r sin(wt) = Re(-j r e^{jwt})
        return imp.ellipse_axes(x, y)[0]

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import impedance_report  # the figures, loaded at plot time

        return impedance_report.plots(self, report_dir, truth)


#: a peak counts for the oscillation test when it is this fraction of the release excursion
OSCILLATION_MIN_RELATIVE = 0.02


def oscillates(
    measured: dict,
    start_m: float,
    damping_ratio: float,
    theory_damping_ratio: float,
    min_relative: float = OSCILLATION_MIN_RELATIVE,
) -> bool:
    """Whether a released window has an oscillation frequency to report.

    Not when the identified or the theory damping ratio is >= 1 (overdamped), nor
    unless ``measured`` (``controllers.impedance.measured_oscillation``) found two
    successive maxima each more than ``min_relative`` of the release excursion
    |start − equilibrium| above the equilibrium: the peak finder, fed a response that
    has settled, picks maxima out of the A/D noise a few counts high."""
    if not (damping_ratio < 1.0 and theory_damping_ratio < 1.0) or not measured["oscillating"]:
        return False
    equilibrium = measured["equilibrium"]
    threshold = min_relative * abs(start_m - equilibrium)
    amplitude = np.asarray(measured["peak_values"], dtype=float) - equilibrium
    big = amplitude > threshold
    return bool(np.any(big[:-1] & big[1:]))


def settling_time_s(t, x, band: float = 0.05) -> float:
    """Time from the window's start until |x| stays within ``band`` of its initial excursion."""
    x = np.abs(np.asarray(x))
    outside = np.nonzero(x > band * x[0])[0]
    return 0.0 if outside.size == 0 else float(t[min(outside[-1] + 1, len(t) - 1)] - t[0])


def fitting_cycle_us(drivers, bitrate_bps: int = 1_000_000) -> int:
    """The shortest cycle (a multiple of 100 µs) in which these drives' traffic would fit
    with the in-drive current loop (state TPDO + 2-byte torque RPDO each)."""
    from hil.protocols import can_timing

    bits = can_timing.cycle_bits([0] + [8, 2] * len(drivers))
    cycle = 100
    while bits * 1e6 / bitrate_bps > cycle:
        cycle += 100
    return cycle
