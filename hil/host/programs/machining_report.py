"""Report of the machining program: the figure ``machining.png``.

Force against its reference (and the true force), the feed velocity and its command,
and the D_f estimate against the truth, with the start of force control marked. Called
from :meth:`MachiningProgram.plots`; matplotlib is imported here, at plot time only.
"""

from __future__ import annotations

from pathlib import Path

from hil.host.programs.machining import DAMPING, FORCE, MachiningProgram
from hil.host.truth import TruthLog


def plots(program: MachiningProgram, report_dir: Path, truth: TruthLog) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    col = program._columns()
    f_r = program.config["force_n"]
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    ax = axes[0]
    ax.plot(col["t_s"], col["force_n"], lw=0.6, color="C0", label="JR3 F_x")
    if not truth.empty:
        ax.plot(truth.t_s, truth.column(FORCE), lw=0.9, color="k", label="true force")
    ax.axhline(f_r, color="C3", ls="--", lw=0.8, label="f_r")
    ax.set_ylabel("force [N]")
    ax.legend(fontsize=7, loc="upper left")
    ax = axes[1]
    ax.plot(col["t_s"], col["velocity_mm_s"], lw=0.6, label="feed velocity 0x606C")
    ax.plot(col["t_s"], col["reference_mm_s"], lw=0.8, label="v_r")
    ax.set_ylabel("feed [mm/s]")
    ax.legend(fontsize=7, loc="upper left")
    ax = axes[2]
    if not truth.empty:
        ax.plot(truth.t_s, truth.column(DAMPING), color="k", lw=0.9, label="D_f (truth)")
    ax.plot(col["t_s"], col["estimate"], color="C2", lw=0.8, label="D_f estimate (RLS)")
    ax.set_ylabel("D_f [N s/mm]")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=7, loc="upper right")
    for a in axes:
        a.grid(alpha=0.3)
        if program.force_start_s is not None:
            a.axvline(program.force_start_s, color="C1", lw=0.8, ls=":")
    mode = "adaptive" if program.config["adaptive"] else "fixed gain"
    axes[0].set_title(f"Machining force control ({mode}): force, feed, D_f")
    fig.tight_layout()
    path = report_dir / "machining.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
