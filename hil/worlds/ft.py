"""Force/torque worlds: an end-effector on three PD3 sensors, and a tool on a JR3.

``ft_shell``: the 3-D rig. A shell-shaped rigid end-effector rests on three
3-axis PD3 sensors (``devices.plants.shell_end_effector``, compliant contacts
with preload: the true T^inv is not the textbook one); scheduled wrenches act
at its load point; the sensor frame can be tilted (the source's 20°). The
nine bridge outputs (``devices.plants.pd3_sensor``: bandwidth, linearity,
hysteresis, noise, saturation, per-channel sensitivity) are what the DAQ
digitises, sampled at the DAQ's ADC instants.

``ft_planar``: the source's planar simulation. A disc (radius 0.12 m, 0.2 kg)
on three 2-axis sensors (springs 900 N/m, damping 10 N·s/m), driven by
sinusoidal F_x, F_y, M_θ; sensor s's x and y are DAQ channels 3s+1 and 3s+2
(the z channels read 0 N).

``[world]`` keys (both): ``linearity_fs``, ``hysteresis_fs``, ``noise_n`` (the
PD3 errors; the source's planar simulation had ideal sensors: set them to
0), ``sensitivities_mv`` (the nine sensors' data-sheet sensitivities, mV per
15 N; without them each is drawn in 500..900 from the seed and only the
host's calibration knows them), any number of ``[[world.fault]]`` (``name``, ``channel`` 1..9,
``fault``,
``t_s``, ``until_s``, ``params``: see below). ``ft_shell`` adds
``[[world.load]]`` (``t_s``, ``until_s``, ``force_n`` [3], ``moment_nm`` [3],
``frame`` "sensor" or "world" (a weight hangs in the world frame), and
``calibration`` (true: the experimenter knows this load and calibrates with
it)), ``tilt`` ([[t_s, degrees], ...], step-wise: the whole rig tilted about
x) and ``sensor_incline_deg`` (default 60) and ``sensor_twist_deg`` (default 30): the sensors sit on
the shell's
inclined inner surface, so every channel is covered by the redundancy). ``ft_planar`` adds
``[[world.wave]]`` (``component`` fx/fy/mz, ``amplitude``, ``omega_rad_s``,
``shape`` sin/cos).

Faults: the PD3 channel faults (``disconnected``, ``peeling``, ``stuck``,
``offset``, ``noise_burst``, ``saturated``, with their parameters) and
``reads_n`` (the source's planar faults: the channel reads a constant force,
``params.value_n``).
"""

from __future__ import annotations

import math

import numpy as np

from devices.pd3.daq import Pd3Daq
from devices.plants.pd3_sensor import FAULT_PARAMS as PD3_FAULT_PARAMS
from devices.plants.pd3_sensor import Pd3Array, Pd3Channel, Pd3Spec
from devices.plants.shell_end_effector import PlanarEndEffector, ShellEndEffector, ShellGeometry
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.worlds.base import TIME_S, World, vector3

PD3_FAULTS = ("disconnected", "peeling", "stuck", "offset", "noise_burst", "saturated")
FAULTS = (*PD3_FAULTS, "reads_n")


FAULT_SCHEMA = {
    "name": (str, REQUIRED),
    "channel": Param(int, REQUIRED, 1, 9),
    "fault": Param(str, REQUIRED, choices=FAULTS),
    "t_s": TIME_S,
    "until_s": TIME_S,
    "params": (dict, {}),
}
LOAD_SCHEMA = {
    "t_s": TIME_S,
    "until_s": TIME_S,
    "force_n": vector3([0.0, 0.0, 0.0], "N"),
    "moment_nm": vector3([0.0, 0.0, 0.0], "N*m"),
    "frame": Param(str, "sensor", choices=("sensor", "world")),
    "calibration": (bool, False),
}
WAVE_COMPONENTS = ("fx", "fy", "mz")
WAVE_SCHEMA = {
    "component": Param(str, REQUIRED, choices=WAVE_COMPONENTS),
    "amplitude": Param(float, REQUIRED, doc="N or N*m"),
    "omega_rad_s": Param(float, REQUIRED, 0.0, unit="rad/s"),
    "shape": Param(str, "sin", choices=("sin", "cos")),
}
COMMON = {
    "linearity_fs": Param(float, 0.02, 0.0, 0.02, doc="of full scale"),
    "hysteresis_fs": Param(float, 0.02, 0.0, 0.02, doc="of full scale"),
    "noise_n": Param(float, 0.01, 0.0, 1.0, unit="N"),
    "sensitivities_mv": Param(list, [], item=Param(float, REQUIRED, 500, 900, unit="mV")),
    "fault": (list, []),
}
#: fault -> schema of its ``params`` (the PD3 model's parameters: types from their defaults,
#: None meaning an optional number; the model checks the values' ranges)
FAULT_PARAM_SCHEMAS = {
    **{
        fault: {
            key: Param(float if default is None else type(default), default)
            for key, default in accepted.items()
        }
        for fault, accepted in PD3_FAULT_PARAMS.items()
    },
    "reads_n": {"value_n": Param(float, 0.0, unit="N")},
}
PLANAR_CHANNELS = (0, 1, 3, 4, 6, 7)  # sensor s: x = 3s, y = 3s + 1 (0-based)
#: (``PlanarEndEffector.channel_forces_xy0`` puts the disc's six forces there)


def tilt_rad(params: dict, t_s: float) -> float:
    angle = 0.0
    for t0, degrees in params.get("tilt", []):
        if t_s >= t0:
            angle = math.radians(degrees)
    return angle


def applied_wrench(params: dict, t_s: float) -> np.ndarray:
    """The scheduled external wrench at t, in the sensor frame ([F; M], 6 or 3 values).

    What the experimenter applied: the truth the scenario's metrics compare with."""
    if "wave" in params:
        return np.array(wave_wrench(params["wave"], t_s))
    wrench = np.zeros(6)
    tilt = tilt_rad(params, t_s)
    for load in params["load"]:
        if load["t_s"] <= t_s < load["until_s"]:
            force, moment = np.asarray(load["force_n"], float), np.asarray(load["moment_nm"], float)
            if load["frame"] == "world":
                force, moment = world_to_sensor(force, tilt), world_to_sensor(moment, tilt)
            wrench += np.concatenate([force, moment])
    return wrench


def wave_wrench(waves: list[dict], t_s: float) -> list[float]:
    """[F_x, F_y, M_θ] of the planar disc's waves at t (plain floats: per sample)."""
    wrench = [0.0, 0.0, 0.0]
    for wave in waves:
        arg = wave["omega_rad_s"] * t_s
        value = wave["amplitude"] * (math.sin(arg) if wave["shape"] == "sin" else math.cos(arg))
        wrench[WAVE_COMPONENTS.index(wave["component"])] += value
    return wrench


def wave_terms(waves: list[dict]) -> list[tuple[int, float, float, bool]]:
    """The waves as :func:`wave_wrench_of` takes them, read once: (component's slot,
    amplitude, omega, sine or not) per wave, in the schedule's order."""
    return [
        (
            WAVE_COMPONENTS.index(wave["component"]),
            wave["amplitude"],
            wave["omega_rad_s"],
            wave["shape"] == "sin",
        )
        for wave in waves
    ]


def wave_wrench_of(terms: list[tuple[int, float, float, bool]], t_s: float) -> list[float]:
    """:func:`wave_wrench` of the waves' :func:`wave_terms` (per sample: no dictionary
    reads), the same operations in the same order."""
    wrench = [0.0, 0.0, 0.0]
    for slot, amplitude, omega, sine in terms:
        arg = omega * t_s
        wrench[slot] += amplitude * (math.sin(arg) if sine else math.cos(arg))
    return wrench


def world_to_sensor(vector: np.ndarray, tilt: float) -> np.ndarray:
    """A world-frame vector in the sensor frame tilted by ``tilt`` about x."""
    c, s = math.cos(tilt), math.sin(tilt)
    x, y, z = np.asarray(vector, dtype=float).reshape(3).tolist()
    return np.array([x, c * y + s * z, -s * y + c * z])  # R_x(tilt)^T, written out: no BLAS


class _FtWorld(World):
    """What both F/T worlds share: the sensors, their faults, the DAQ's analogue input."""

    PARAMS = COMMON
    NEEDS = (("pd3_daq", 1),)

    @classmethod
    def parse(cls, file, table) -> dict:
        """The common keys and the scheduled faults (each checked by the sensor model)."""
        params = super().parse(file, table)
        sensitivities = params["sensitivities_mv"]
        if sensitivities and len(sensitivities) != 9:
            raise ConfigError(
                file,
                "world.sensitivities_mv",
                "9 sensitivities in mV per full scale, each 500..900 (or none)",
            )
        faults = []
        for i, raw in enumerate(params["fault"]):
            where = f"world.fault[{i}]"
            fault = check_table(file, where, raw, FAULT_SCHEMA)
            if fault["until_s"] <= fault["t_s"]:
                raise ConfigError(file, f"{where}.until_s", "must be after t_s")
            check_table(
                file, f"{where}.params", fault["params"], FAULT_PARAM_SCHEMAS[fault["fault"]]
            )
            if fault["fault"] != "reads_n":
                try:  # the sensor model knows its faults' parameters: ask a throw-away channel
                    Pd3Channel(rng=np.random.default_rng(0)).inject(
                        fault["fault"], 0.0, **fault["params"]
                    )
                except (TypeError, ValueError) as err:
                    raise ConfigError(file, f"{where}.params", str(err)) from None
            faults.append(fault)
        params["fault"] = faults
        return params

    def __init__(self, devices, params: dict, seed: int):
        daqs = [d for d in devices if isinstance(d, Pd3Daq)]
        if not daqs:
            raise ValueError("an F/T world needs a pd3_daq in the cell")
        self.daq = daqs[0]
        self.params = params
        rng = np.random.default_rng(seed)
        spec = Pd3Spec(
            linearity_fs=params["linearity_fs"],
            hysteresis_fs=params["hysteresis_fs"],
            noise_n=params["noise_n"],
        )
        self.sensors = Pd3Array(
            n_sensors=3,
            axes=3,
            spec=spec,
            rng=rng,
            sensitivities=params["sensitivities_mv"] or None,
        )
        self.faults = params["fault"]
        self._active: set[int] = set()
        self._fault_edges_s = sorted({f[k] for f in self.faults for k in ("t_s", "until_s")})
        self._faults_checked_s = math.inf  # the schedule was last applied at (none yet)
        self._next_fault_edge_s = -math.inf  # and holds until
        self._forced_readings: list[tuple[int, float]] = []  # active reads_n: (channel, mV)
        self._last_t: float | None = None
        self.true_forces_n = [0.0] * 9
        self._applied_at: tuple[float, list[float]] | None = None  # (t_s, applied_wrench)
        #: the last truth row and the two lists it was made of (the callers do not mutate it)
        self._truth_row: tuple = (None, None, {})
        #: the keys of :meth:`truth`, in their order (built once, not per cycle)
        self.truth_keys = (
            *(f"applied_wrench.{i}" for i in range(len(applied_wrench(params, 0.0)))),
            *(f"true_forces_n.{i}" for i in range(len(self.true_forces_n))),
        )
        self.daq.analog_input = self.sample
        self.daq.sensor_faults = self.inject_live

    def sample(self, t_s: float) -> tuple[list[float], list[bool]]:
        """The DAQ's analogue input at ``t_s``: the nine bridge outputs (mV) and open-circuit
        flags, as lists (per ADC sample: no arrays built)."""
        dt = 0.0 if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        forces = self.true_forces(t_s, dt)
        self.true_forces_n = forces
        if not self._faults_checked_s <= t_s < self._next_fault_edge_s:
            self._schedule_faults(t_s)
        millivolts = self.sensors.step_list(forces, dt, t_s)
        for channel, mv in self._forced_readings:  # reads_n: a constant force, in order
            millivolts[channel] = mv
        return millivolts, self.sensors.open_circuit_list()

    def inject_live(self, fault: str, channel: int, params: dict) -> None:
        """A fault injected while running (telemetry ``@control/inject`` to node 16):
        ``clear`` heals the channel; a PD3 fault starts now."""
        sensor = self.sensors.channels[channel - 1]
        if fault == "clear":
            sensor.clear_fault()
        else:
            sensor.inject(fault, self.daq.clock.now_s, **params)

    def _schedule_faults(self, t_s: float) -> None:
        """Start and end the scheduled faults whose window ``t_s`` entered or left. The
        schedule changes only at a fault's ``t_s`` or ``until_s``: :meth:`sample` calls
        this again only at or after the next of them."""
        for i, fault in enumerate(self.faults):
            active = fault["t_s"] <= t_s < fault["until_s"]
            if active and i not in self._active:
                self._active.add(i)
                if fault["fault"] != "reads_n":
                    self.sensors.channels[fault["channel"] - 1].inject(
                        fault["fault"], t_s, **fault["params"]
                    )
            elif not active and i in self._active:
                self._active.discard(i)
                if fault["fault"] != "reads_n":
                    self.sensors.channels[fault["channel"] - 1].clear_fault()
        self._forced_readings = [
            (
                fault["channel"] - 1,
                fault["params"].get("value_n", 0.0)
                / 15.0
                * self.sensors.channels[fault["channel"] - 1].sensitivity_mv_per_fs,
            )
            for i, fault in enumerate(self.faults)
            if i in self._active and fault["fault"] == "reads_n"
        ]
        self._faults_checked_s = t_s
        self._next_fault_edge_s = min((e for e in self._fault_edges_s if e > t_s), default=math.inf)

    def true_forces(self, t_s: float, dt_s: float) -> np.ndarray:
        raise NotImplementedError

    def step(self, now_us: int) -> None:
        pass  # the DAQ's ADC pulls the bridges at its own instants

    def truth(self, now_us: int) -> dict[str, float]:
        """The wrench applied to the rig now (sensor frame, [F; M]: 6 values on the shell,
        3 on the planar disc) and the sensors' true forces at the DAQ's last sample."""
        t_s, applied = now_us * 1e-6, self._applied_at
        if applied is None or applied[0] != t_s:
            applied = (t_s, applied_wrench(self.params, t_s).tolist())
        wrench, forces = applied[1], self.true_forces_n
        row = self._truth_row
        if row[0] is wrench and row[1] is forces:  # the shell between two schedule instants
            return row[2]
        values = dict(zip(self.truth_keys, wrench + forces))
        self._truth_row = (wrench, forces, values)
        return values


class FtShellWorld(_FtWorld):
    kind = "ft_shell"
    PARAMS = {
        **COMMON,
        "load": (list, []),
        "tilt": Param(
            list,
            [],
            item=Param(list, REQUIRED, length=2, item=Param(float)),
            doc="[[t_s, degrees], ...]",
        ),
        "sensor_incline_deg": Param(float, 60.0, 0.0, 90.0, unit="deg"),
        "sensor_twist_deg": Param(float, 30.0, -180.0, 180.0, unit="deg"),
    }

    @classmethod
    def parse(cls, file, table) -> dict:
        params = super().parse(file, table)
        loads = []
        for i, raw in enumerate(params["load"]):
            where = f"world.load[{i}]"
            load = check_table(file, where, raw, LOAD_SCHEMA)
            if load["until_s"] <= load["t_s"]:
                raise ConfigError(file, f"{where}.until_s", "must be after t_s")
            loads.append(load)
        params["load"] = loads
        return params

    def __init__(self, devices, params: dict, seed: int = 0):
        super().__init__(devices, params, seed)
        self.plant = ShellEndEffector(
            ShellGeometry(
                sensor_incline_rad=math.radians(params["sensor_incline_deg"]),
                sensor_twist_rad=math.radians(params["sensor_twist_deg"]),
            )
        )
        #: the instants at which the applied wrench or the tilt steps
        self._schedule_edges_s = sorted(
            {load[k] for load in params["load"] for k in ("t_s", "until_s")}
            | {t0 for t0, _degrees in params["tilt"]}
        )
        self._segment: tuple = (math.inf, -math.inf, None, None)  # (from, until, wrench, forces)

    def true_forces(self, t_s: float, dt_s: float) -> list[float]:
        """The nine support forces at ``t_s``. The loads and the tilt are step-wise in time, so
        the (quasi-static) forces are too: computed again only when ``t_s`` leaves the span
        between two of the schedule's instants."""
        start, end, wrench, forces = self._segment
        if not start <= t_s < end:
            wrench = applied_wrench(self.params, t_s).tolist()
            forces = self.plant.support_forces(
                wrench, gravity_tilt_rad=tilt_rad(self.params, t_s)
            ).tolist()
            edges = self._schedule_edges_s
            start = max((e for e in edges if e <= t_s), default=-math.inf)
            end = min((e for e in edges if e > t_s), default=math.inf)
            self._segment = (start, end, wrench, forces)
        self._applied_at = (t_s, wrench)
        return forces  # the span's own list: nobody writes it


class FtPlanarWorld(_FtWorld):
    kind = "ft_planar"
    PARAMS = {**COMMON, "wave": (list, [])}

    @classmethod
    def parse(cls, file, table) -> dict:
        params = super().parse(file, table)
        params["wave"] = [
            check_table(file, f"world.wave[{i}]", raw, WAVE_SCHEMA)
            for i, raw in enumerate(params["wave"])
        ]
        return params

    def __init__(self, devices, params: dict, seed: int = 0):
        super().__init__(devices, params, seed)
        self.plant = PlanarEndEffector()
        self._waves = wave_terms(params["wave"])

    def true_forces(self, t_s: float, dt_s: float) -> list[float]:
        """The disc stepped to ``t_s`` under the waves; its six contact forces in the x and
        y channels of the nine (``PLANAR_CHANNELS``), 0 N in the z channels."""
        if dt_s > 0:
            wrench = wave_wrench_of(self._waves, t_s)
            self._applied_at = (t_s, wrench)
            self.plant.step(wrench, dt_s)
        return self.plant.channel_forces_xy0()  # the layout of PLANAR_CHANNELS


#: the F/T worlds' kinds (what a host program that reads the PD3 array accepts)
KINDS = (FtShellWorld.kind, FtPlanarWorld.kind)
