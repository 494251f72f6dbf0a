"""Report of the tentacle program: ``tentacle_profiles.png`` and ``tentacle_tip_path.png``.

The per-axis positions and speeds as the host saw them (TPDOs), and the real tip path
(world truth) against the constant-curvature targets. Called from
:meth:`TentacleProgram.plots`; matplotlib is imported here, at plot time only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controllers import tentacle_kinematics as tk
from hil.host.programs.tentacle import BENDS, TentacleProgram
from hil.host.truth import TruthLog

TIP_SAMPLE_CYCLES = 20  # the real tip path is plotted every 20 truth rows (46 us each)


def plots(program: TentacleProgram, report_dir: Path, truth: TruthLog) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(program.t)
    pos = np.asarray(program.positions, dtype=float)
    files = []
    fig, (ax_p, ax_v) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    window = max(1, round(0.01 / (program.loop.period_us * 1e-6)))  # 10 ms
    for i in range(pos.shape[1]):
        label = f"node {program.config['nodes'][i // 3]} axis {i % 3}"
        ax_p.plot(t, pos[:, i], label=label, lw=1)
        speed = (pos[window:, i] - pos[:-window, i]) / (t[window:] - t[:-window])
        ax_v.plot(t[window:] - 0.5 * (t[window] - t[0]), speed, lw=1)
    for m in program.moves:
        ax_p.axvline(m["cycle"] * program.loop.period_us * 1e-6, color="grey", lw=0.5, ls=":")
    ax_p.set_ylabel("position actual 0x6064 [steps]")
    ax_v.set_ylabel("velocity [steps/s], 10 ms window")
    ax_v.set_xlabel("time [s]")
    ax_p.legend(fontsize=7, ncol=3)
    ax_p.set_title("Tentacle: per-axis profiles as the host saw them (TPDOs)")
    fig.tight_layout()
    files.append(report_dir / "tentacle_profiles.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    if not truth.empty:
        bends = truth.vector(BENDS, 6)[::TIP_SAMPLE_CYCLES].reshape(-1, 3, 2)
        tips = np.array([tk.tip_pose(program.geometry, b)[:3, 3] for b in bends]) * 1000
        fig, axes = plt.subplots(1, 2, figsize=(11, 5))
        for ax, (a, b, na, nb) in zip(axes, [(0, 2, "x", "z"), (0, 1, "x", "y")]):
            ax.plot(tips[:, a], tips[:, b], lw=1, label="real tip (world)")
            ax.plot(tips[0, a], tips[0, b], "o", ms=4, color="C0", label="start")
            for k, m in enumerate(program.moves):
                target = tk.tip_pose(program.geometry, m["bends"])[:3, 3] * 1000
                ax.plot(
                    target[a],
                    target[b],
                    "x",
                    color="C3",
                    label="kinematic target" if k == 0 else None,
                )
                backbone = tk.backbone_points(program.geometry, m["bends"]) * 1000
                ax.plot(backbone[:, a], backbone[:, b], color="C3", lw=0.4, alpha=0.5)
            ax.set_xlabel(f"{na} [mm]")
            ax.set_ylabel(f"{nb} [mm]")
            _widen_flat_limits(ax)
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle("Tentacle tip path: real arm vs constant-curvature targets")
        fig.tight_layout()
        files.append(report_dir / "tentacle_tip_path.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def _widen_flat_limits(ax, half_width_mm: float = 1.0) -> None:
    """A run too short for the tip to move draws a single point: give each flat axis a
    +-1 mm span, which matplotlib would otherwise widen with a singular-limits warning."""
    (x0, y0), (x1, y1) = ax.dataLim.get_points()
    if x1 - x0 <= 0.0:
        ax.set_xlim(x0 - half_width_mm, x0 + half_width_mm)
    if y1 - y0 <= 0.0:
        ax.set_ylim(y0 - half_width_mm, y0 + half_width_mm)
