"""Report of the current_loop program: ``current_loop_phases.png`` and ``root_locus.png``.

The phases as the host received them (reference, current actual, D/A command), and the
root locus of the host's model with the measured growth per cycle of the ``p`` phases.
Called from :meth:`CurrentLoopProgram.plots`; matplotlib is imported here, at plot time
only.
"""

from __future__ import annotations

from pathlib import Path

import math

import numpy as np

from controllers import current_control as cc
from hil.host.programs.current_loop import CurrentLoopProgram
from hil.host.truth import TruthLog


def plots(program: CurrentLoopProgram, report_dir: Path, truth: TruthLog) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    ran = [i for i in range(len(program.phases)) if program._phase_arrays(i) is not None]
    if ran:
        cols = min(3, len(ran))
        rows = math.ceil(len(ran) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
        for ax, i in zip(axes.ravel(), ran):
            t, r, y, u = program._phase_arrays(i)
            phase = program.phases[i]
            ax.plot(t * 1e3, r, color="k", lw=1, ls="--", label="reference")
            ax.step(t * 1e3, y, where="post", lw=1, label="current actual (A/D)")
            ax.set_title(
                f"{phase['name']}: {phase['controller']}"
                + (f" kp={phase['kp']:g}" if phase["kp"] else ""),
                fontsize=9,
            )
            ax.set_xlabel("time in phase [ms]")
            ax.set_ylabel("current [A]")
            ax.grid(alpha=0.3)
            twin = ax.twinx()
            twin.plot(t * 1e3, u, color="C3", lw=0.6, alpha=0.5)
            twin.set_ylim(-11, 11)
            twin.set_ylabel("D/A [V]", color="C3", fontsize=8)
        for ax in axes.ravel()[len(ran) :]:
            ax.axis("off")
        axes[0, 0].legend(fontsize=7, loc="lower right")
        fig.suptitle("Current loop over the bus (TPDO 0x6078, RPDO 0x2010)")
        fig.tight_layout()
        files.append(report_dir / "current_loop_phases.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    files.append(
        plot_root_locus(
            report_dir / "root_locus.png",
            cc.ElectricalModel() if program.model is None else program.model,
            [
                (p["kp"], program.metrics(truth).get(f"{p['name']}.growth_per_cycle"))
                for p in program.phases
                if p["controller"] == "p"
            ],
        )
    )
    return files


def plot_root_locus(path: Path, model: cc.ElectricalModel, measured) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    limit = cc.p_gain_limit(model)
    gains = np.linspace(0, 1.3 * limit, 400)
    roots = cc.root_locus(model, gains)
    fig, (ax, ax_z) = plt.subplots(1, 2, figsize=(11, 5))
    theta = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(theta), np.sin(theta), color="grey", lw=0.8)
    for k in range(roots.shape[1]):
        ax.scatter(roots[:, k].real, roots[:, k].imag, c=gains, s=3, cmap="viridis")
    at_limit = cc.root_locus(model, [limit])[0]
    ax.plot(at_limit.real, at_limit.imag, "rx", ms=9, label=f"K = {limit:.2f} (limit)")
    ax.plot([model.a], [0], "ko", mfc="none", label="open-loop pole a")
    ax.plot([0], [0], "ks", mfc="none", label="A/D delay pole")
    ax.set_aspect("equal")
    ax.set_xlabel("Re z")
    ax.set_ylabel("Im z")
    ax.legend(fontsize=8)
    ax.set_title(
        f"Root locus, P control with one-sample A/D delay (g = {model.drive_gain:g})", fontsize=9
    )
    ax.grid(alpha=0.3)
    ax_z.plot(gains, np.abs(roots).max(axis=1), label="model: max |z|")
    points = [(k, z) for k, z in measured if z is not None]
    if points:
        ks, zs = zip(*points)
        ax_z.plot(ks, zs, "o", color="C3", label="measured over the bus")
    ax_z.axhline(1.0, color="grey", lw=0.8)
    ax_z.axvline(limit, color="r", lw=0.8, ls="--")
    ax_z.set_xlabel("P gain K [D/A V per A]")
    ax_z.set_ylabel("pole magnitude |z|")
    ax_z.legend(fontsize=8)
    ax_z.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
