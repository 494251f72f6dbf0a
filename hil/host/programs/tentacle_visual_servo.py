"""Host program of the tentacle's visual servo: the source's look-then-move loop over a camera.

The tentacle program's arm (three stepper cards, nine axes, synchronised starts) is
steered to each ``[[target]]`` (three signed planar bends; the target is where the
constant-curvature model puts the tip for them, seen through the scenario's camera) in
``iterations`` steps: iteration 0 is open loop (the kinematic command), then each
iteration measures the tip in the first camera frame exposed after the arm stopped,
corrects the commanded bends with the image-based servo
(:class:`controllers.tentacle_visual_servo.VisualServo`) and moves again.

The camera (``[world.camera]``, :mod:`hil.worlds.camera`) is not on the CAN bus: its
frames come over Zenoh (a subscriber the runner attaches, ``attach_camera``), used at their
stamped due time in stepped time (:class:`hil.host.camera_input.CameraInput`), so a
stepped run is deterministic. The host knows the camera as the experimenter does: the
same ``[world.camera]`` table (its schedule and calibration), checked against the
camera's own ``@info`` when it connects.

Metrics (``metrics.json``; names are this scenario's interface), k = 1, 2, 3 for the
targets and i = 0 .. iterations-1 for the iterations:

- ``target<k>.distance_px.<i>``: distance of the measured tip from the target's pixels
  in the frame iteration i used (what the servo saw);
- ``target<k>.distance_mm.<i>``: from the world's truth, the real tip's distance from the
  target tip [mm] at that frame's exposure (not with ``hil host`` against a daemon);
- ``target<k>.open_loop_mm`` / ``target<k>.closed_loop_mm``: iteration 0 and the last one;
  ``reduction_factor_min``: the smallest open/closed ratio over the targets;
- ``camera_frames``: frames the host used or skipped; ``camera_latency_ms_max``: largest
  due - capture of those frames; ``iterations_done``: iterations measured;
  ``targets_lost_from_view``: targets given up because the tip left the sensor;
- the tentacle program's ``bus_*`` figures and ``lost_steps_total``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from controllers import tentacle_kinematics as tk
from controllers.pinhole_camera import PinholeCamera
from controllers.tentacle_visual_servo import VisualServo, tip_pixels
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.host.camera_input import CameraInput, CameraTimeout
from hil.host.programs.tentacle import (
    BENDS,
    LOST_STEPS,
    PROGRAM_SCHEMA as TENTACLE_SCHEMA,
    TARGET_REACHED,
    TentacleProgram,
)
from hil.host.truth import TruthLog
from hil.protocols.camera_observation import latency_us

PROGRAM_SCHEMA = {
    **TENTACLE_SCHEMA,
    "start_s": Param(float, 0.2, 0.0, unit="s", doc="when the first target is commanded"),
    "iterations": Param(
        int, 4, 1, 50, doc="moves per target: the open-loop one, then the corrections"
    ),
    "gain": Param(float, 1.0, 0.0, 2.0, low_open=True, doc="servo gain per iteration"),
    "damping_px": Param(float, 1.0, 0.0, 1000.0, unit="px", doc="damped least squares"),
    "camera_timeout_s": Param(
        float, 2.0, 0.0, 600.0, low_open=True, unit="s", doc="wait for a due frame at most"
    ),
    "camera_connect": Param(
        str,
        "",
        doc="Zenoh endpoint of the camera for hil host ('': the in-process camera of hil "
        "run, or [world.camera] listen when it names a port)",
    ),
}
TARGET_SCHEMA = {
    "bend_deg": Param(
        list,
        REQUIRED,
        length=3,
        item=Param(float, REQUIRED, -170.0, 170.0, unit="deg"),
        doc="signed planar bend of each segment (+: towards +x)",
    ),
}


class TentacleVisualServoProgram(TentacleProgram):
    kind = "tentacle_visual_servo"
    PARAMS = PROGRAM_SCHEMA
    TABLES = ("program", "target")

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super(TentacleProgram, cls).parse(file, data, cell)  # not its [[shape]]s
        config["shapes"] = []  # no schedule: the servo decides the moves
        targets = []
        for i, raw in enumerate(data.get("target", [])):
            targets.append(check_table(file, f"target[{i}]", raw, TARGET_SCHEMA))
        if not targets:
            raise ConfigError(file, "target", "needs at least one [[target]] table")
        config["targets"] = targets
        ids = {d.node_id for d in cell.devices if d.kind == "stepper_card"}
        for node in config["nodes"]:
            if node not in ids:
                raise ConfigError(
                    file, "program.nodes", f"node {node} is not a stepper_card of the cell"
                )
        camera = cell.world_params.get("camera")
        if cell.world != "tentacle" or camera is None:
            raise ConfigError(
                file, "world.camera", "the visual servo needs the tentacle world's camera table"
            )
        if 1e6 / camera["frame_rate_hz"] < cell.cycle_us:
            raise ConfigError(
                file,
                "world.camera.frame_rate_hz",
                f"{camera['frame_rate_hz']:g} frames/s is faster than the cycle "
                f"({cell.cycle_us} us); accepted: at most {1e6 / cell.cycle_us:g}",
            )
        config["camera"] = camera
        return config

    def __init__(self, config: dict, network, loop):
        super().__init__(config, network, loop)
        camera = config["camera"]
        self.camera_model = PinholeCamera.from_table(camera)
        self.camera_name = camera["name"]
        self.camera = CameraInput(
            camera["frame_rate_hz"],
            latency_us(camera["latency_ms"]),
            loop.period_us,
            loop.stepped,
            config["camera_timeout_s"],
        )
        self.servos = []
        for target in config["targets"]:
            q = [math.radians(b) for b in target["bend_deg"]]
            self.servos.append(
                VisualServo(
                    self.geometry,
                    self.camera_model,
                    tip_pixels(self.geometry, self.camera_model, q),
                    config["gain"],
                    config["damping_px"],
                )
            )
        self.target_index = -1
        self.iteration = 0
        self.command = [0.0, 0.0, 0.0]  # signed planar bends [rad]
        self.phase = "waiting"
        self.arrived_us = 0
        #: one row per measured iteration
        self.iterations: list[dict] = []
        #: targets given up because the tip was off the sensor after a move
        self.lost_from_view: list[int] = []
        #: every frame the host received: (frame, capture_us, due_us, u, v, used_us)
        self.frames: list[tuple] = []
        self._last_uv = (math.nan, math.nan)

    def attach_camera(self, source) -> None:
        """The camera's frames: a Zenoh subscriber (``hil.services.open_camera``) or a
        recording's (``hil.host.camera_input.RecordedCamera``)."""
        if hasattr(source, "info"):
            self._check_camera(source.info(max(5.0, self.config["camera_timeout_s"])))
        self.camera.attach(source)

    def _check_camera(self, info: dict) -> None:
        mine = self.config["camera"]
        wrong = [k for k in ("frame_rate_hz", "latency_ms", "name") if info.get(k) != mine[k]]
        if wrong:
            raise CameraTimeout(
                "the camera's @info differs from the scenario's [world.camera] in "
                + ", ".join(f"{k} ({info.get(k)!r}, expected {mine[k]!r})" for k in wrong)
            )

    def _move(self, command: list[float]) -> None:
        self.command = [float(v) for v in command]
        self.command_bends(tk.planar_bends(self.command), s_curve=False)
        self.phase = "moving"

    def _arrived(self) -> bool:
        return all(
            axis.statusword & TARGET_REACHED and axis.position == target
            for axis, target in zip(self._axes, self.targets)
        )

    def update(self, t_s: float) -> None:
        now_us = self.loop.cycle * self.loop.period_us
        frames = self.camera.due(now_us)
        for o in frames:
            self.frames.append((o.frame, o.capture_us, o.due_us, o.u_px, o.v_px, now_us))
        if self.phase == "waiting" and t_s >= self.config["start_s"]:
            self._next_target()
        elif self.phase == "moving" and self._arrived():
            arrived_us = self.camera.device_us(now_us)  # the frames' time base
            if arrived_us is not None:
                self.phase, self.arrived_us = "settling", arrived_us
        elif self.phase == "settling":
            for o in frames:
                if o.capture_us < self.arrived_us:
                    continue  # exposed while the arm still moved
                if o.visible:
                    self._measure(o)
                else:  # the tip is off the sensor: nothing to servo on, next target
                    self.lost_from_view.append(self.target_index)
                    self._next_target()
                break

    def _next_target(self) -> None:
        self.target_index += 1
        self.iteration = 0
        if self.target_index >= len(self.servos):
            self.phase = "done"
            return
        target = self.config["targets"][self.target_index]["bend_deg"]
        self._move([math.radians(b) for b in target])  # open loop: the kinematic command

    def _measure(self, o) -> None:
        servo = self.servos[self.target_index]
        self._last_uv = (o.u_px, o.v_px)
        self.iterations.append(
            {
                "target": self.target_index,
                "iteration": self.iteration,
                "capture_us": o.capture_us,
                "due_us": o.due_us,
                "u_px": o.u_px,
                "v_px": o.v_px,
                "distance_px": servo.distance_px((o.u_px, o.v_px)),
                "command": list(self.command),
            }
        )
        self.iteration += 1
        if self.iteration < self.config["iterations"]:
            self._move(servo.correct(self.command, (o.u_px, o.v_px)))
        else:
            self._next_target()

    def host_values(self) -> dict[str, float]:
        values = super().host_values()
        values.update(
            {
                "servo.target": float(self.target_index),
                "servo.iteration": float(self.iteration),
                "servo.u_px": self._last_uv[0],
                "servo.v_px": self._last_uv[1],
                **{f"servo.command_rad.{i}": q for i, q in enumerate(self.command)},
            }
        )
        return values

    def target_tip_m(self, k: int) -> np.ndarray:
        q = [math.radians(b) for b in self.config["targets"][k]["bend_deg"]]
        return tk.tip_pose(self.geometry, tk.planar_bends(q))[:3, 3]

    def real_distance_mm(self, row: dict, truth: TruthLog) -> float:
        """The real tip (world truth at the frame's exposure) from the target tip [mm]."""
        bends = truth.vector_at(BENDS, 6, row["capture_us"] * 1e-6).reshape(3, 2)
        real = tk.tip_pose(self.geometry, bends)[:3, 3]
        return float(np.linalg.norm(real - self.target_tip_m(row["target"])) * 1000)

    def metrics(self, truth: TruthLog) -> dict:
        metrics: dict = {
            "iterations_done": len(self.iterations),
            "targets_lost_from_view": len(self.lost_from_view),
        }
        for row in self.iterations:
            key = f"target{row['target'] + 1}"
            metrics[f"{key}.distance_px.{row['iteration']}"] = round(row["distance_px"], 4)
        if self.frames:
            metrics["camera_frames"] = len(self.frames)
            metrics["camera_latency_ms_max"] = max(f[2] - f[1] for f in self.frames) / 1000
        if self.budget is not None:
            from hil.host import bus_budget

            metrics.update(bus_budget.budget_metrics(self.budget))
        if not truth.empty:
            factors = []
            for k in range(len(self.servos)):
                rows = [r for r in self.iterations if r["target"] == k]
                distances = [self.real_distance_mm(r, truth) for r in rows]
                for r, d in zip(rows, distances):
                    metrics[f"target{k + 1}.distance_mm.{r['iteration']}"] = round(d, 4)
                if distances:
                    metrics[f"target{k + 1}.open_loop_mm"] = round(distances[0], 4)
                    metrics[f"target{k + 1}.closed_loop_mm"] = round(distances[-1], 4)
                if len(distances) == self.config["iterations"] > 1:
                    factors.append(distances[0] / max(distances[-1], 1e-9))
            if factors:
                metrics["reduction_factor_min"] = round(min(factors), 2)
            metrics["lost_steps_total"] = int(np.abs(truth.vector_at(LOST_STEPS, 9, np.inf)).sum())
        return metrics

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import tentacle_visual_servo_report  # matplotlib at plot time

        return tentacle_visual_servo_report.plots(self, report_dir, truth)
