"""The ``jr3_payload`` world: a tool on a flange-mounted JR3 behind its CAN bridge, swung
and pushed (``devices.plants.tool_payload``)."""

from __future__ import annotations

import math

import numpy as np

from devices.jr3.bridge import Jr3Bridge
from devices.plants.tool_payload import PayloadMotion, ToolPayload
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.worlds.base import TIME_S, World, vector3


#: the keys of :meth:`Jr3PayloadWorld.truth`, in their order
TRUTH_KEYS = tuple(f"payload.wrench_change.{i}" for i in range(6))

PUSH_SCHEMA = {"t_s": TIME_S, "until_s": TIME_S, "force_n": vector3(REQUIRED, "N")}


class PayloadSchedule:
    """The payload's wrench on the sensor: swinging only inside the ``swing`` windows
    (each starts at θ = 0), at rest in the mounting pose between them; pushes on the
    scenario's clock."""

    def __init__(self, params: dict):
        payload = ToolPayload(
            mass_kg=params["mass_kg"],
            centre_of_mass_m=tuple(params["centre_of_mass_m"]),
            tip_m=tuple(params["tip_m"]),
            swing_amplitude_rad=math.radians(params["swing_deg"]),
            swing_frequency_hz=params["swing_hz"],
        )
        self.motion = PayloadMotion(
            payload, [(p["t_s"], p["until_s"], p["force_n"]) for p in params["push"]]
        )
        self.windows = [tuple(w) for w in params["swing"]]
        #: the last :meth:`block`'s times and rows (the truth of a cycle reuses its row)
        self._block_times: list[float] = []
        self._block_rows: np.ndarray | None = None
        self._at_rest: np.ndarray | None = None
        self._rest_rows: dict[int, np.ndarray] = {}  # at rest, per block length (read-only)

    def wrench(self, t_s: float) -> np.ndarray:
        for start, end in self.windows:
            if start <= t_s < end:
                return self.motion.wrench(t_s, t_s - start)
        return self.motion.wrench(t_s)

    __call__ = wrench  # a ``wrench_source`` that also offers :meth:`block`

    def block(self, times_s) -> np.ndarray:
        """:meth:`wrench` at each of ``times_s`` at once, ``(n, 6)``: row k is bit for bit
        ``wrench(times_s[k])`` (``PayloadMotion.wrench_block``); the JR3 bridge asks for
        a cycle's head samples this way."""
        times = (
            times_s
            if type(times_s) is list
            else np.asarray(times_s, dtype=float).reshape(-1).tolist()
        )
        windows = self.windows
        if times and self._quiet(times):  # at rest, nothing pushing: the one rest row
            rows = self._rest_rows.get(len(times))
            if rows is None:
                row = self.motion.wrench_block(times[:1])[0]
                rows = self._rest_rows[len(times)] = np.tile(row, (len(times), 1))
        else:
            swings = []
            for t_s in times:
                swing = None
                for start, end in windows:
                    if start <= t_s < end:
                        swing = t_s - start
                        break
                swings.append(swing)
            rows = self.motion.wrench_block(times, swings)
        self._block_times, self._block_rows = times, rows
        return rows.copy()

    def _quiet(self, times: list[float]) -> bool:
        """No swing window and no push holds any of ``times`` (all numbers): every row is
        the payload at rest (``wrench(t)`` is then the same for every t)."""
        early, late = min(times), max(times)
        total = sum(times)
        if total != total:  # a NaN (min and max would not see every one)
            return False
        for start, end in self.windows:
            if start <= late and early < end:
                return False
        for start, end, _ in self.motion.pushes:
            if start <= late and early < end:
                return False
        return True

    def wrench_now(self, t_s: float) -> list[float]:
        """:meth:`wrench` at ``t_s`` as floats: the last block's row when the block had
        that instant (the JR3's last head sample of a cycle falls on the cycle's end),
        the same bits without the physics done twice."""
        times = self._block_times
        if times and times[-1] == t_s:
            return self._block_rows[-1].tolist()
        if t_s in times:
            return self._block_rows[times.index(t_s)].tolist()
        return self.wrench(t_s).tolist()

    def at_rest(self) -> np.ndarray:
        """The tool at rest with nothing pushing: what zeroing removes (computed once: it
        depends on the payload alone)."""
        if self._at_rest is None:
            self._at_rest = self.motion.wrench(-1.0)
        return self._at_rest.copy()


class Jr3PayloadWorld(World):
    """``jr3_payload``: a tool on a flange-mounted JR3, swung and pushed (see
    ``devices.plants.tool_payload``); ``[world]``: ``mass_kg``, ``centre_of_mass_m``,
    ``tip_m``, ``swing_deg``, ``swing_hz``, ``swing`` ([[t_start, t_end], ...]) and
    ``[[world.push]]`` (``t_s``, ``until_s``, ``force_n``: half-sine pulses on the tip)."""

    kind = "jr3_payload"
    PARAMS = {
        "mass_kg": Param(float, 1.2, 0.0, 100.0, unit="kg"),
        "centre_of_mass_m": vector3([0.0, 0.01, 0.06], "m"),
        "tip_m": vector3([0.0, 0.0, 0.15], "m"),
        "swing_deg": Param(float, 30.0, 0.0, 180.0, unit="deg", doc="amplitude"),
        "swing_hz": Param(float, 0.5, 0.0, 50.0, unit="Hz"),
        "swing": Param(
            list,
            [],
            item=Param(list, REQUIRED, length=2, item=Param(float, low=0.0)),
            doc="[[t_start_s, t_end_s], ...]",
        ),
        "push": (list, []),
    }
    NEEDS = (("jr3_bridge", 1),)

    def __init__(self, devices, params: dict, seed: int = 0):
        bridges = [d for d in devices if isinstance(d, Jr3Bridge)]
        if not bridges:
            raise ValueError("the jr3_payload world needs a jr3_bridge in the cell")
        self.bridge = bridges[0]
        self.schedule = PayloadSchedule(params)
        self.bridge.wrench_source = self.schedule  # wrench(t), and a block at once
        self._rest = self.schedule.at_rest().tolist()

    @classmethod
    def parse(cls, file, table) -> dict:
        params = super().parse(file, table)
        for i, window in enumerate(params["swing"]):
            if not window[0] < window[1]:
                raise ConfigError(
                    file,
                    f"world.swing[{i}]",
                    "expected [t_start_s, t_end_s] with t_start_s < t_end_s",
                )
        pushes = []
        for i, raw in enumerate(params["push"]):
            push = check_table(file, f"world.push[{i}]", raw, PUSH_SCHEMA)
            if push["until_s"] <= push["t_s"]:
                raise ConfigError(file, f"world.push[{i}].until_s", "must be after t_s")
            pushes.append(push)
        params["push"] = pushes
        return params

    def step(self, now_us: int) -> None:
        pass  # the sensor samples the payload at its own 8 kHz

    def truth(self, now_us: int) -> dict[str, float]:
        """The payload's wrench on the sensor now less its wrench at rest in the mounting
        pose (what the bridge's zeroing removes), [F; M]."""
        now = self.schedule.wrench_now(now_us * 1e-6)
        return dict(zip(TRUTH_KEYS, [w - r for w, r in zip(now, self._rest)]))
