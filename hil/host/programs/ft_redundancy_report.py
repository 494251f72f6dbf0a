"""Report of the ft_redundancy program: ``ft_wrench.png``, ``ft_fault_errors.png``,
``isolability.png`` and ``isolability.json``.

The raw and fault-tolerant wrench against the applied one (faults shaded), the RMS error
per fault window, and the isolability of the calibrated arrangement. Called from
:meth:`FtRedundancyProgram.plots`; matplotlib is imported here, at plot time only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from controllers import ft_redundancy as ftr
from hil.host.programs.ft_redundancy import APPLIED_WRENCH, FtRedundancyProgram, _fault_groups
from hil.host.truth import TruthLog


def plots(program: FtRedundancyProgram, report_dir: Path, truth: TruthLog) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: list[Path] = []
    t = np.asarray(program.t)
    raw, est = np.asarray(program.raw), np.asarray(program.estimates)
    applied = None if truth.empty else truth.vector_at(APPLIED_WRENCH, program.wrench_size, t)
    names = (
        ("F_x [N]", "F_y [N]", "M_θ [N·m]")
        if program.planar
        else ("F_x [N]", "F_y [N]", "F_z [N]", "M_x [N·m]", "M_y [N·m]", "M_z [N·m]")
    )
    fig, axes = plt.subplots(len(names), 1, figsize=(11, 1.8 * len(names) + 1), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, names)):
        ax.plot(t, raw[:, k], lw=0.8, color="C3", label="raw T·F^d")
        ax.plot(t, est[:, k], lw=0.8, color="C0", label="fault-tolerant estimate")
        if applied is not None:
            ax.plot(t, applied[:, k], lw=0.8, color="k", ls="--", label="applied (truth)")
        ax.set_ylabel(name, fontsize=8)
        ax.grid(alpha=0.3)
        for fault in program.config["faults"]:
            ax.axvspan(fault["t_s"], fault["until_s"], color="orange", alpha=0.12)
    axes[0].legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title("Wrench from nine redundant channels (faults shaded)")
    fig.tight_layout()
    files += _isolability_report(program, report_dir)
    path = report_dir / "ft_wrench.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    metrics = program.metrics(truth)
    windows = [
        (name, metrics.get(f"{name}.rms_error_raw_n"), metrics.get(f"{name}.rms_error_n"))
        for name in _fault_groups(program.config["faults"])
        if f"{name}.rms_error_n" in metrics
    ]
    if windows:
        fig, ax = plt.subplots(figsize=(max(6, 0.55 * len(windows) + 2), 4))
        x = np.arange(len(windows))
        ax.bar(x - 0.2, [w[1] for w in windows], 0.4, color="C3", label="raw")
        ax.bar(x + 0.2, [w[2] for w in windows], 0.4, color="C0", label="estimate")
        if "fault_free.rms_error_n" in metrics:
            ax.axhline(
                metrics["fault_free.rms_error_n"],
                color="k",
                lw=0.8,
                ls=":",
                label="fault-free estimate",
            )
        ax.set_xticks(x, [w[0] for w in windows], rotation=45, ha="right", fontsize=7)
        ax.set_ylabel("RMS force error [N]")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        path = report_dir / "ft_fault_errors.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files


def _isolability_report(program: FtRedundancyProgram, report_dir: Path) -> list[Path]:
    """isolability.json and a |cos| map of the calibrated arrangement: which channel
    faults can be told apart, and the smallest fault that is detected / located."""
    if program.calibration is None:
        return []
    import matplotlib.pyplot as plt

    threshold = float(program.threshold) if program.threshold > 0 else None
    report = ftr.isolability(program.calibration, threshold=threshold)
    names = [f"ch{ch}" for ch in program.config["channels"]]

    def pair(p):
        return [names[p[0]], names[p[1]]]

    document = {
        "channels": names,
        "cos": np.round(np.asarray(report["cos"]), 4).tolist(),
        "confusable_pairs": [pair(p) + [round(p[2], 4)] for p in report["confusable_pairs"]],
        "separable_pairs": [pair(p) for p in report["separable_pairs"]],
        "dependent_triples": [[names[i] for i in t] for t in report["dependent_triples"]],
        "column_norms": np.round(np.asarray(report["column_norms"]), 4).tolist(),
    }
    for key in ("min_detectable_fault_n", "min_isolable_fault_n"):
        if key in report:
            document[key] = [
                None if not np.isfinite(v) else round(float(v), 4) for v in report[key]
            ]
    path_json = report_dir / "isolability.json"
    path_json.write_text(json.dumps(document, indent=2))
    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    image = ax.imshow(np.asarray(report["cos"]), vmin=0, vmax=1, cmap="magma")
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    fig.colorbar(image, ax=ax, label="|cos| between residual directions q_j, q_k")
    ax.set_title("Isolability: near 1 = a fault on one is taken for the other", fontsize=9)
    fig.tight_layout()
    path_png = report_dir / "isolability.png"
    fig.savefig(path_png, dpi=110)
    plt.close(fig)
    return [path_json, path_png]
