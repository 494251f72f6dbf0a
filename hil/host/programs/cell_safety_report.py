"""Report of the cell_safety program: the figure ``cell_safety.png``.

Distance (truth and laser scanner), interaction level, mode and stop, the drives' speeds
against the commanded limit, contact force against the force limit, over time. Called
from :meth:`CellSafetyProgram.plots`; matplotlib is imported here, at plot time only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.host.programs.cell_safety import DISTANCE, CellSafetyProgram
from hil.host.truth import TruthLog
from hil.protocols import safe_motion as sm


def plots(program: CellSafetyProgram, report_dir: Path, truth: TruthLog) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = program._array()
    t = data["t_s"]
    fig, axes = plt.subplots(5, 1, figsize=(11, 12), sharex=True)
    ax = axes[0]
    if not truth.empty:
        ax.plot(truth.t_s, truth.column(DISTANCE), label="person (truth)", lw=1.2)
    ax.plot(t, data["scanner_m"], label="laser scanner (PLC)", lw=0.8, ls="--")
    for border in program.config["borders_m"]:
        ax.axhline(border, color="grey", lw=0.6, ls=":")
    ax.set_ylabel("distance [m]")
    ax.legend(fontsize=8, loc="upper right")
    axes[1].step(t, data["level"], where="post")
    axes[1].set_ylabel("interaction level")
    axes[1].set_yticks([1, 2, 3, 4])
    ax = axes[2]
    ax.step(t, data["mode"], where="post", label="active mode")
    ax.step(t, data["stop"], where="post", label="stop request (1 OS, 2 ES)", color="C3")
    ax.set_yticks([0, 1, 2, 3, 4])
    ax.set_ylabel("mode / stop")
    ax.legend(fontsize=8, loc="upper right")
    ax = axes[3]
    for i, node in enumerate(program.drive_nodes):
        ax.plot(t, data["speeds_mm_s"][:, i], lw=0.8, label=f"node {node}")
    limit = data["speed_limit_mm_s"]
    limit = np.where(limit >= sm.NO_LIMIT, np.nan, limit)
    ax.step(t, limit, where="post", color="k", lw=1.5, label="speed limit (command)")
    ax.set_ylabel("speed [mm/s] (safe-speed SRDO)")
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    ax = axes[4]
    ax.plot(t, data["contact_force_n"], label="contact force (JR3, PLC)")
    force_limit = data["force_limit_n"]
    force_limit = np.where(force_limit >= sm.NO_LIMIT, np.nan, force_limit)
    ax.step(t, force_limit, where="post", color="k", label="force limit")
    ax.set_ylabel("force [N]")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8, loc="upper right")
    fig.suptitle("Cell safety: the person, the PLC's mode and the limits at the drives")
    fig.tight_layout()
    path = report_dir / "cell_safety.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
