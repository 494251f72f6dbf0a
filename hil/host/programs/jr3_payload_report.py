"""Report of the jr3_payload program: the figure ``jr3_payload.png``.

The six wrench components as the bridge streamed them, against the payload's wrench
change (truth), with the async and sync phases shaded. Called from
:meth:`Jr3PayloadProgram.plots`; matplotlib is imported here, at plot time only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.host.programs.jr3_payload import Jr3PayloadProgram
from hil.host.truth import TruthLog


def plots(program: Jr3PayloadProgram, report_dir: Path, truth: TruthLog) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ("F_x [N]", "F_y [N]", "F_z [N]", "M_x [N·m]", "M_y [N·m]", "M_z [N·m]")
    fig, axes = plt.subplots(6, 1, figsize=(11, 11), sharex=True)
    if program.samples:
        t = np.array([s.t_s for s in program.samples])
        measured = np.array([s.wrench for s in program.samples])
        grid = np.linspace(t.min(), t.max(), 4000)
        change = None if truth.empty else program._truth(truth, grid)
        for k, ax in enumerate(axes):
            if change is not None:
                ax.plot(grid, change[:, k], color="k", lw=0.8, ls="--", label="payload (truth)")
            ax.plot(t, measured[:, k], ".", ms=1.2, color="C0", label="JR3 via the bridge")
            ax.set_ylabel(names[k], fontsize=8)
            ax.grid(alpha=0.3)
    for phase in program.phases:
        for ax in axes:
            ax.axvspan(
                phase["t_s"],
                phase["until_s"],
                alpha=0.06,
                color="C1" if phase["mode"] == "async" else "C2",
            )
    axes[0].legend(fontsize=7, loc="upper right", markerscale=8)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title("JR3 payload: async (orange) and sync (green) streaming against the model")
    fig.tight_layout()
    path = report_dir / "jr3_payload.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
