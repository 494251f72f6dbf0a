"""Host program of the tentacle scenario: 3 cards × 3 axes bend a 3-segment cable-driven arm.

Control path (bus only): for each scheduled shape the program computes each
cable's length change with the constant-curvature model
(``controllers.tentacle_kinematics``), turns it into motor steps, scales each
axis's speed, acceleration, deceleration (and jerk) by its share of the
longest move so all nine axes arrive together, arms start-on-SYNC on every
card and sends the nine set-points by SDO: the next SYNC releases them at once.
Axis state comes back in TPDOs every cycle.

Metrics (``metrics.json``; names are this scenario's interface):

- ``shapes``: number of shapes commanded;
- ``start_skew_max_cycles``: over all shape changes, the largest spread of the
  cycle in which the moving axes' set-points were released and they left
  standstill (statusword bits 14 and 10 in the host's TPDOs);
- ``arrival_skew_max_cycles``: the same for the cycle they reported target reached;
- ``position_error_steps_max``: final issued position vs commanded target;
- ``move_time_s_max``: longest time from command to all axes at target;
- ``bus_frames_per_cycle``, ``bus_bits_per_cycle``, ``bus_load_pct``: the cyclic
  traffic (SYNC and the nine cards' TPDOs) with worst-case stuffing at 1 Mbit/s
  (``hil.host.bus_budget``; over 100 % is also said at start-up);

and, from the world's recorded truth (``hil run``; not ``hil host`` against a daemon,
where there is none): ``tentacle.bend_rad.*``, ``tentacle.lost_steps.*`` and
``tentacle.load_torque_nm.*``:

- ``tip_error_mm_max`` / ``tip_error_mm_mean``: distance between the tip of the
  real arm (world truth: real shaft angles through the elastic plant) and the
  kinematic target tip, at the end of each shape's hold;
- ``lost_steps_total``: steps the motors lost (world truth);
- ``peak_load_torque_nm``: the largest cable load torque on any motor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controllers import tentacle_kinematics as tk
from drivers.stepper_card import VELOCITY_UNIT_SPS, StepperCardDriver, velocity_units
from hil.host import bus_budget
from hil.host.program import HostProgram
from hil.host.truth import TruthLog
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.params import node_id
from hil.protocols import can_timing
from hil.protocols import stepper_card_od as card_od
from hil.protocols.cia402 import Mode

MIN_SPEED_SPS = 0.5


def ramp_schema(
    steps_per_rev: int,
    speed_sps: float,
    acceleration_sps2: float,
    deceleration_sps2: float,
    jerk_sps3: float,
) -> dict[str, Param]:
    """The card's motor and ramp parameters with their EDS limits (0x2100+n:1 steps per
    revolution, a multiple of the motor's 50 rotor teeth; 0x6081 profile velocity in
    0.1 step/s; 0x6083/0x6084 acceleration/deceleration; 0x60A4 jerk, UNSIGNED32)."""
    return {
        "steps_per_rev": Param(
            int, steps_per_rev, card_od.STEPS_PER_REV_MIN, card_od.STEPS_PER_REV_MAX, step=50
        ),
        "max_speed_sps": Param(
            float, speed_sps, MIN_SPEED_SPS, card_od.VELOCITY_MAX * VELOCITY_UNIT_SPS, unit="step/s"
        ),
        "acceleration_sps2": Param(
            float, acceleration_sps2, card_od.ACCEL_MIN, card_od.ACCEL_MAX, unit="step/s^2"
        ),
        "deceleration_sps2": Param(
            float, deceleration_sps2, card_od.ACCEL_MIN, card_od.ACCEL_MAX, unit="step/s^2"
        ),
        "jerk_sps3": Param(float, jerk_sps3, 1.0, 2**32 - 1, unit="step/s^3"),
    }


PROGRAM_SCHEMA = {
    "nodes": Param(
        list, [4, 5, 6], length=3, item=node_id(), doc="the stepper cards of the three segments"
    ),
    **ramp_schema(1000, 4000.0, 20000.0, 40000.0, 400000.0),
}
SHAPE_SCHEMA = {
    "t_s": Param(float, REQUIRED, 0.0, unit="s"),
    "bend_deg": Param(
        list,
        REQUIRED,
        length=3,
        item=Param(list, REQUIRED, length=2, item=Param(float, REQUIRED, unit="deg")),
        doc="[theta_deg, phi_deg] per segment",
    ),
    "profile": Param(str, "T", choices=("T", "S")),
}
#: the truth this program reads (``hil.worlds.TentacleWorld.truth``): 3 segments x (theta,
#: phi), and per axis (card by card, axes 0-2) the steps lost and the cable's load torque
BENDS, LOST_STEPS, LOAD_TORQUE = (
    "tentacle.bend_rad",
    "tentacle.lost_steps",
    "tentacle.load_torque_nm",
)
AXES = 9
WAITING_FOR_SYNC = 1 << 14  # the card's statusword bit 14 (see its EDS)
TARGET_REACHED = 1 << 10  # statusword bit 10 (a plain int: the per-cycle path)


class TentacleProgram(HostProgram):
    kind = "tentacle"
    PARAMS = PROGRAM_SCHEMA
    TABLES = ("program", "shape")

    @classmethod
    def parse(cls, file, data: dict, cell) -> dict:
        config = super().parse(file, data, cell)
        shapes = []
        for i, raw in enumerate(data.get("shape", [])):
            where = f"shape[{i}]"
            shape = check_table(file, where, raw, SHAPE_SCHEMA)
            if shapes and shape["t_s"] <= shapes[-1]["t_s"]:
                raise ConfigError(file, f"{where}.t_s", "shapes must be in increasing time")
            shapes.append(shape)
        if not shapes:
            raise ConfigError(file, "shape", "needs at least one [[shape]] table")
        config["shapes"] = shapes
        ids = {d.node_id for d in cell.devices if d.kind == "stepper_card"}
        for node in config["nodes"]:
            if node not in ids:
                raise ConfigError(
                    file,
                    "program.nodes",
                    f"node {node} is not a stepper_card of the cell ({sorted(ids)})",
                )
        return config

    def __init__(self, config: dict, network, loop):
        super().__init__(config, network, loop)
        self.geometry = tk.TentacleGeometry()
        self.drivers = [StepperCardDriver(network, node, n_axes=3) for node in config["nodes"]]
        self.shapes = config["shapes"]
        self.next_shape = 0
        self.targets = np.zeros(9)
        self.moves: list[dict] = []
        self._tracking: dict | None = None  # the last move while an axis has not arrived
        self._pending: list[int] = []  # its moving axes that have not arrived
        self._moving_count = 0
        self.t: list[float] = []
        #: per cycle the nine positions (0x6064) the host read, as ints
        self.positions: list[list[int]] = []
        self._tpdo_ids: dict[int, list[int]] = {}
        self.budget = None  # the cyclic traffic on the bus, once set up
        axes = [f"node{node}.axis{i}" for node in config["nodes"] for i in range(3)]
        self._value_names = (
            [f"{a}.position_steps" for a in axes],
            [f"{a}.target_steps" for a in axes],
        )
        self._axes = [axis for driver in self.drivers for axis in driver.axes]

    @property
    def axes(self):
        """The nine axes, card by card (the same list every time)."""
        return self._axes

    def setup(self) -> None:
        for driver in self.drivers:
            self.configure(driver)
            driver.start()
            self.enable(driver)
        self.budget = bus_budget.cycle_budget(self.drivers, self.loop.period_us)
        if not self.budget.fits:
            bus_budget.warn_if_over_budget(self.budget, self.kind, self._overload_consequence())

    def _overload_consequence(self) -> str:
        """What a real 1 Mbit/s bus would do with this cycle's frames (the start-up warning):
        which TPDOs arbitration pushes past the cycle, the best case without stuffing, and
        the shortest cycle that carries the worst case."""
        frames = [(0x080, 0)] + [
            (cob_id, size)
            for driver in self.drivers
            for cob_id, size in zip(self._tpdo_ids[driver.node_id], driver.cyclic_frame_sizes())
        ]
        cycle, bitrate = self.loop.period_us, self.budget.bitrate_bps
        late = can_timing.late_frames(frames, cycle, bitrate)
        unstuffed = can_timing.cycle_bits([dlc for _, dlc in frames], stuffing="none")
        shortest_us = -(-self.budget.bits * 1_000_000 // bitrate)
        ends = ", ".join(f"0x{can_id:03X} ends at bit {end}" for can_id, end in late)
        return (
            f"In arbitration order (SYNC, then by COB-ID) {ends} of {cycle * bitrate // 10**6}: "
            "a real bus finishes it only in the next cycle, so the backlog grows every cycle "
            "until a transmit queue overflows and the host reads stale positions. Without stuffing "
            f"the cycle is {unstuffed} bit times ({unstuffed * 1e6 / (cycle * bitrate):.0%}): "
            "whether it fits depends on the data. A cycle of at least "
            f"{shortest_us} us carries the worst case (the scenarios use 2000 us)"
        )

    def configure(self, driver: StepperCardDriver) -> None:
        """Pre-operational part of the set-up: state TPDOs, steps per revolution, pp mode."""
        self._tpdo_ids[driver.node_id] = driver.configure_cyclic_state(cycle_us=self.loop.period_us)
        for axis in driver.axes:
            driver.set_steps_per_rev(axis.axis, self.config["steps_per_rev"])
            axis.set_mode(Mode.PROFILE_POSITION)

    def enable(self, driver: StepperCardDriver) -> None:
        """Operational part: enable the axes, arm start-on-SYNC, join the SYNC barrier."""
        for axis in driver.axes:
            axis.enable()
        driver.arm_start_on_sync(0b111)
        self.loop.add_driver(driver, self._tpdo_ids[driver.node_id])

    #: scenario inputs settable while running (telemetry ``@control/input``) and their
    #: ranges: the card's EDS limits of the objects they end up in (0x6081 profile velocity
    #: in 0.1 step/s, 0x6083/0x6084 profile acceleration/deceleration, 0x60A4 jerk: UNSIGNED32)
    INPUTS = {
        key: (float(PROGRAM_SCHEMA[key].low), float(PROGRAM_SCHEMA[key].high))
        for key in ("max_speed_sps", "acceleration_sps2", "deceleration_sps2", "jerk_sps3")
    }

    def set_input(self, name: str, value: float) -> dict:
        """Change a ramp parameter for the shapes still to come."""
        if name not in self.INPUTS:
            raise ValueError(f"unknown input {name!r}; accepted: {', '.join(self.INPUTS)}")
        if not value > 0:
            raise ValueError(f"input {name} must be positive, got {value}")
        self.config[name] = float(value)
        return {"name": name, "value": float(value)}

    def _command(self, shape: dict) -> None:
        bends = np.radians(np.asarray(shape["bend_deg"], dtype=float))
        self.command_bends(bends, s_curve=shape["profile"] == "S")

    def command_bends(self, bends: np.ndarray, s_curve: bool) -> None:
        """Move the arm to ``bends`` ((theta, phi) per segment, rad): each axis's steps by
        the constant-curvature model, ramps scaled so all nine arrive together, released
        on the next SYNC."""
        dl = tk.cable_displacements_m(self.geometry, bends)
        steps = np.rint(tk.cable_steps(self.geometry, dl, self.config["steps_per_rev"])).ravel()
        now = np.array([axis.position for axis in self.axes], dtype=float)
        distance = np.abs(steps - now)
        longest = max(distance.max(), 1.0)
        c = self.config
        for axis, target, d in zip(self.axes, steps, distance):
            share = max(d / longest, 1e-3)
            axis.configure_profile(
                velocity=max(
                    velocity_units(c["max_speed_sps"] * share), velocity_units(MIN_SPEED_SPS)
                ),
                acceleration=max(1, round(c["acceleration_sps2"] * share)),
                deceleration=max(1, round(c["deceleration_sps2"] * share)),
                s_curve=s_curve,
                jerk=max(1, round(c["jerk_sps3"] * share)) if s_curve else None,
            )
        for axis, target in zip(self.axes, steps):
            axis.move_to(int(target))
        self.targets = steps
        move = {
            "cycle": self.loop.cycle,
            "bends": bends,
            "start": now,
            "targets": steps,
            "moving": distance > 0,
            "left": {},
            "arrived": {},
        }
        self.moves.append(move)
        moving = [i for i, m in enumerate(move["moving"].tolist()) if m]
        self._tracking = move if moving else None
        self._pending = moving  # the moving axes that have not arrived yet
        self._moving_count = len(moving)

    def update(self, t_s: float) -> None:
        positions = [axis.position for axis in self._axes]
        self.t.append(t_s)
        self.positions.append(positions)
        if self._tracking is not None:
            self._track(self._tracking, positions)
        if self.next_shape < len(self.shapes) and t_s >= self.shapes[self.next_shape]["t_s"]:
            if self.moves:
                self.moves[-1]["hold_end_s"] = t_s
            self._command(self.shapes[self.next_shape])
            self.next_shape += 1

    def host_values(self) -> dict[str, float]:
        """What the host sees this cycle (recorded on ``/host/values``): each axis's position
        (0x6064, steps, from its TPDO) and target, by ``node<N>.axis<n>``."""
        names = self._value_names
        values = dict(zip(names[0], [axis.position for axis in self.axes]))
        values.update(zip(names[1], self.targets.tolist()))
        return values

    def _track(self, move: dict, positions: list[int]) -> None:
        """Release cycle (statusword: no longer waiting for SYNC, target not reached) and
        arrival cycle (target reached at the commanded position) of each moving axis; the
        move is followed until every moving axis has arrived."""
        cycle = self.loop.cycle
        left, arrived, targets, axes = move["left"], move["arrived"], move["targets"], self._axes
        pending = self._pending
        for i in pending:
            statusword = axes[i].statusword
            reached = statusword & TARGET_REACHED
            if i not in left and not statusword & WAITING_FOR_SYNC and not reached:
                left[i] = cycle
            if i in left and reached and positions[i] == targets[i]:
                arrived[i] = cycle
        if len(arrived) + len(pending) > self._moving_count:  # some arrived now
            self._pending = [i for i in pending if i not in arrived]
            if not self._pending:
                self._tracking = None

    def _tip_error_mm(self, move: dict, truth: TruthLog) -> float:
        """At the end of a shape's hold (the last one's: the run's end), the real tip
        against the kinematic target."""
        bends = truth.vector_at(BENDS, 6, move.get("hold_end_s", np.inf)).reshape(3, 2)
        target_tip = tk.tip_pose(self.geometry, move["bends"])[:3, 3]
        real_tip = tk.tip_pose(self.geometry, bends)[:3, 3]
        return float(np.linalg.norm(real_tip - target_tip) * 1000)

    def metrics(self, truth: TruthLog) -> dict:
        period_s = self.loop.period_us * 1e-6
        start_skew = [
            max(m["left"].values()) - min(m["left"].values()) for m in self.moves if m["left"]
        ]
        arrival_skew = [
            max(m["arrived"].values()) - min(m["arrived"].values())
            for m in self.moves
            if m["arrived"]
        ]
        move_times = [
            (max(m["arrived"].values()) - m["cycle"]) * period_s
            for m in self.moves
            if m["arrived"] and len(m["arrived"]) == int(m["moving"].sum())
        ]
        final = np.asarray(self.positions[-1], dtype=float) if self.positions else np.zeros(9)
        metrics = {
            "shapes": len(self.moves),
            "start_skew_max_cycles": int(max(start_skew, default=0)),
            "arrival_skew_max_cycles": int(max(arrival_skew, default=0)),
            "position_error_steps_max": float(np.max(np.abs(final - self.targets))),
            "move_time_s_max": round(max(move_times, default=0.0), 4),
        }
        if self.budget is not None:
            metrics.update(bus_budget.budget_metrics(self.budget))
        if not truth.empty:  # physical truth: only when the world's stream was recorded
            tip_errors = [self._tip_error_mm(m, truth) for m in self.moves]
            torques = truth.vector(LOAD_TORQUE, AXES)
            metrics.update(
                {
                    "tip_error_mm_max": round(max(tip_errors, default=0.0), 4),
                    "tip_error_mm_mean": round(
                        float(np.mean(tip_errors)) if tip_errors else 0.0, 4
                    ),
                    "lost_steps_total": int(
                        np.abs(truth.vector_at(LOST_STEPS, AXES, np.inf)).sum()
                    ),
                    "peak_load_torque_nm": round(max(0.0, float(torques.max())), 4),
                }
            )
        return metrics

    def plots(self, report_dir: Path, truth: TruthLog) -> list[Path]:
        from hil.host.programs import tentacle_report  # the figures, loaded at plot time

        return tentacle_report.plots(self, report_dir, truth)
