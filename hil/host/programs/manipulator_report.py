"""Report of the manipulator program: the figure ``manipulator.png`` and its samples.

References against joint angles and the commanded and applied torques (with the
drive's limit), per joint; the samples as CSV. Called from
:meth:`ManipulatorProgram.plots`; matplotlib is imported here, at plot time only.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hil.host.programs.manipulator import ManipulatorProgram
from hil.host.truth import TruthLog


def plots(program: ManipulatorProgram, report_dir: Path, truth: TruthLog) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not program.samples:
        return []
    t, cols = program._columns()
    c = program.config
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for j in range(2):
        ax, ax_t = axes[0, j], axes[1, j]
        ax.plot(t, cols["reference"][:, j], "k--", lw=0.8, label="reference r")
        ax.plot(t, cols["theta_d"][:, j], color="C2", lw=1, label="reference model theta_d")
        ax.plot(t, cols["theta"][:, j], color="C0", lw=1.2, label="theta (encoder)")
        ax.set_ylabel(f"joint {j + 1} angle [rad]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
        ax_t.plot(t, cols["command_nm"][:, j], color="C1", lw=0.8, label="commanded")
        ax_t.plot(t, cols["torque_nm"][:, j], color="C3", lw=1.1, label="applied (0x6077)")
        limit = program.drivers[j].max_torque_nm
        if math.isfinite(limit):
            for sign in (1, -1):
                ax_t.axhline(sign * limit, color="grey", ls=":", lw=1)
            ax_t.text(t[0], limit, f" limit {limit:g} N*m (0x6072)", fontsize=7, va="bottom")
        sat = cols["limit"][:, j] > 0
        if sat.any():
            ax_t.fill_between(
                t,
                0,
                1,
                where=sat,
                transform=ax_t.get_xaxis_transform(),
                color="C3",
                alpha=0.1,
                label="bit 11 set",
            )
        span = 1.4 * max(float(np.abs(cols["torque_nm"][:, j]).max()), 1.0)
        if float(np.abs(cols["command_nm"][:, j]).max()) > span:
            ax_t.set_ylim(-span, span)  # the applied torque stays readable
            ax_t.set_title("commanded torque clipped to the axes", fontsize=7)
        ax_t.set_ylabel(f"joint {j + 1} torque [N*m]")
        ax_t.set_xlabel("time [s]")
        ax_t.grid(alpha=0.3)
        ax_t.legend(fontsize=7, loc="upper right")
    servo = "servo " + (c["design"] if c["servo"] else "off")
    aw = "anti-windup on" if c["anti_windup"] else "anti-windup off"
    fig.suptitle(
        f"Two-link arm over the bus: {c['reference']} reference, {servo}, {aw}, "
        f"model payload {c['model_payload_kg']:g} kg"
    )
    fig.tight_layout()
    path = report_dir / "manipulator.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path, program._write_samples(report_dir / "manipulator_samples.csv", t, cols)]
