"""The PNG figures of an evaluation (matplotlib, Agg backend), one function per figure.

Each takes results.json's content (and the records, for per-trial data), draws one figure
into ``outdir`` atomically and returns its file name.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from taskctl.core.io import atomic_write_bytes
from taskctl.evaluation.paper.log import RecordKey
from taskctl.evaluation.paper.published import GRASP, PAPER, STAGE1, STAGE2, TRAJ_STARTS
from taskctl.evaluation.paper.tasks import row_label, row_method
from taskctl.trials.stage2 import GRID_X_MM, GRID_Y_MM

COLOURS = {"spiral": "tab:gray", "dqn": "tab:orange", "ppo": "tab:blue", "dqn_finetuned": "tab:red",
           "ppo_finetuned": "tab:green", "dqn_touch": "tab:brown", "ppo_touch": "tab:purple"}


def colour(row: str) -> str:
    """A row's colour: its method's (a policy-only row and its assisted row share it)."""
    return COLOURS[row_method(row)]

PEG_RADIUS_MM = 4.85

#: Method -> its nominal (unperturbed) trial records, by start index.
Nominal = Mapping[str, list[dict[str, Any]]]


def _save(fig: Any, path: Path) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    plt.close(fig)
    return path.name


def _peg(ax: Any, grid: bool = True) -> None:
    from matplotlib.patches import Circle, Rectangle

    ax.add_patch(Circle((0, 0), PEG_RADIUS_MM, fill=False, color="tab:green", lw=2, label="peg (r 4.85 mm)"))
    if grid:
        ax.add_patch(Rectangle((GRID_X_MM[0], GRID_Y_MM[0]), GRID_X_MM[1] - GRID_X_MM[0], GRID_Y_MM[1] - GRID_Y_MM[0],
                               fill=False, color="0.4", ls="--", lw=1, label="grid region"))
    ax.set_aspect("equal")
    ax.set_xlim(GRID_X_MM[0] - 2, GRID_X_MM[1] + 2)
    ax.set_ylim(GRID_Y_MM[0] - 2, GRID_Y_MM[1] + 2)
    ax.set_xlabel("x offset from the peg axis (mm)")


def robustness(results: Mapping[str, Any], nominal: Nominal, outdir: Path) -> str:
    """Each method's starts in the plane, success or failure."""
    import matplotlib.pyplot as plt

    done = list(nominal)
    fig, axes = plt.subplots(1, len(done), figsize=(4.0 * len(done), 4.6), squeeze=False, sharey=True,
                             layout="constrained")
    for ax, m in zip(axes[0], done, strict=True):
        xy = np.array([r["start_mm"] for r in nominal[m]])
        ok = np.array([bool(r["result"]["success"]) for r in nominal[m]])
        ax.scatter(xy[ok, 0], xy[ok, 1], s=14, c="tab:blue", label=f"success ({ok.sum()})")
        ax.scatter(xy[~ok, 0], xy[~ok, 1], s=14, c="purple", marker="x", label=f"failure ({(~ok).sum()})")
        _peg(ax)
        ax.set_title(f"{row_label(m)}: SR {results['methods'][m]['success_rate'] * 100:.0f} %")
    axes[0][0].legend(loc="lower left", fontsize=7, framealpha=0.9)
    axes[0][0].set_ylabel("y offset from the peg axis (mm)")
    fig.suptitle(f"Robustness: {len(nominal[done[0]])} random starts, {results['arguments']['budget_s']:g} s budget")
    return _save(fig, outdir / "robustness.png")


def runtime(results: Mapping[str, Any], nominal: Nominal, outdir: Path) -> str:
    """Box plots of the stage-2 time per method, the mean with its 95 % interval, the paper's times."""
    import matplotlib.pyplot as plt

    done = list(nominal)
    fig, ax = plt.subplots(figsize=(1.6 * len(done) + 3, 4.5))
    data = [[r["result"]["time_s"] for r in nominal[m]] for m in done]
    ax.boxplot(data, whis=(2.5, 97.5), showfliers=True, tick_labels=[row_label(m) for m in done])
    for i, m in enumerate(done, start=1):
        t = results["methods"][m]["time_s"]
        ax.errorbar([i + 0.25], [t["mean"]], yerr=[[t["mean"] - t["ci95_low"]], [t["ci95_high"] - t["mean"]]],
                    fmt="o", color=colour(m), capsize=4, label="mean, 95 % CI" if i == 1 else None)
    ax.axhline(results["arguments"]["budget_s"], color="0.5", ls=":", lw=1, label="budget (failures)")
    for m, v in PAPER["time_s"].items():
        if m in done:
            i = done.index(m) + 1
            ax.plot([i - 0.3, i + 0.3], [v, v], color="black", ls="--", lw=1.2,
                    label="paper" if m == "ppo_finetuned" or "ppo_finetuned" not in done else None)
    ax.set_ylabel("stage 2 time (s, simulated)")
    ax.set_title("Run time per method (box: quartiles, whiskers: 2.5-97.5 %)")
    ax.legend(fontsize=8, loc="center right")
    ax.tick_params(axis="x", labelsize=8)
    return _save(fig, outdir / "runtime_box.png")


def trajectories(results: Mapping[str, Any], nominal: Nominal, outdir: Path) -> str:
    """The measured x/y paths of the tool from the first 12 starts, per row, with its measured ATS
    (the set-points where a record has no measured path)."""
    import matplotlib.pyplot as plt

    done = list(nominal)
    fig, axes = plt.subplots(1, len(done), figsize=(4.0 * len(done), 4.6), squeeze=False, sharey=True,
                             layout="constrained")
    for ax, m in zip(axes[0], done, strict=True):
        for j, r in enumerate(r for r in nominal[m] if r["index"] < TRAJ_STARTS):
            res = r["result"]
            path = np.asarray(res.get("measured_path_mm") or res["path_mm"])
            col = plt.get_cmap("tab20")(j % 20)
            s = r["start_mm"]
            ax.plot(s[0], s[1], "o" if res["success"] else "x", color=col, ms=5)
            if len(path) >= 2:
                ax.plot(path[:, 0], path[:, 1], "-", color=col, lw=1.0 if row_method(m) != "spiral" else 0.5)
        _peg(ax, grid=True)
        a = results["methods"][m].get("ats_measured_12")
        ax.set_title(f"{row_label(m)}: ATS {a:.2f}" if a is not None else f"{row_label(m)}: no success", fontsize=9)
    axes[0][0].set_ylabel("y offset from the peg axis (mm)")
    fig.suptitle(f"Measured tool paths from the first {TRAJ_STARTS} starts, up to the drop (o: success, x: failure); "
                 "ATS on the measured path")
    return _save(fig, outdir / "trajectories.png")


def pipeline_stages(pipe: Mapping[str, Any], outdir: Path) -> str:
    """Stacked simulated time by stage for each pipeline seed, against the paper's times."""
    import matplotlib.pyplot as plt

    runs = pipe["runs"]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(runs) + 2), 4.5))
    groups = [("stage 1: Return, Detect, Approach", STAGE1, "tab:blue"),
              ("stage 2: Align, LowerTo, RotateToMesh", STAGE2, "tab:orange"),
              ("Grasp (before stage 1)", GRASP, "0.75"),
              ("Release + Retreat", ("Release", "Retreat"), "0.55")]
    x = np.arange(len(runs))
    bottom = np.zeros(len(runs))
    for label, names, shade in groups:
        h = np.array([sum(r["stages"].get(n, 0.0) for n in names) for r in runs])
        ax.bar(x, h, bottom=bottom, color=shade, label=label, width=0.7)
        bottom += h
    for xi, r in enumerate(runs):
        if not r["success"]:
            ax.text(float(xi), float(bottom[xi]) + 0.3, "fail", ha="center", fontsize=7, color="red")
    ax.axhline(PAPER["pipeline_s"], color="black", ls="--", lw=1, label="paper: stages 1+2 ~15 s")
    ax.axhline(PAPER["stage1_s"], color="tab:blue", ls=":", lw=1, label="paper: stage 1 ~9 s")
    ax.set_xticks(x, [str(r["seed"]) for r in runs], fontsize=8)
    ax.set_xlabel("pipeline seed (platform pose, viewing pose)")
    ax.set_ylabel("simulated time (s)")
    ax.set_title("Whole pipeline: simulated time by stage (stages 1 and 2 at the bottom)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(fig, outdir / "pipeline_stages.png")


def perturbations(results: Mapping[str, Any], ms: list[str], outdir: Path) -> str:
    """Success rate of the methods ``ms``, nominal and under each perturbation."""
    import matplotlib.pyplot as plt

    pert = results["perturbations"]
    keys_ = ["nominal", *pert]
    fig, ax = plt.subplots(figsize=(1.3 * len(keys_) * max(1, len(ms)) / 2 + 3, 4.2))
    w = 0.8 / len(ms)
    for i, m in enumerate(ms):
        vals = [results["methods"][m].get("success_rate", np.nan) if k == "nominal"
                else pert[k].get(m, {}).get("success_rate", np.nan) for k in keys_]
        ax.bar(np.arange(len(keys_)) + (i - (len(ms) - 1) / 2) * w, np.asarray(vals, float) * 100, w,
               color=colour(m), label=row_label(m))
    ax.set_xticks(np.arange(len(keys_)), keys_, rotation=20, fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"Robustness to perturbations (first {results['arguments']['perturb_starts']} starts)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(fig, outdir / "perturbations.png")


def write_figures(results: Mapping[str, Any], records: Mapping[RecordKey, dict[str, Any]],
                  outdir: Path) -> dict[str, str]:
    """The PNGs (Agg backend) that the results call for; returns name -> file name."""
    import matplotlib

    matplotlib.use("Agg")

    figs: dict[str, str] = {}
    done = [m for m, s in results["methods"].items() if s.get("n")]
    nominal = {m: sorted((r for (k, mm, p, _), r in records.items() if k == "trial" and mm == m and p == ""),
                         key=lambda r: r["index"]) for m in done}
    if done:
        figs["robustness"] = robustness(results, nominal, outdir)
        figs["runtime"] = runtime(results, nominal, outdir)
        figs["trajectories"] = trajectories(results, nominal, outdir)
    if results["pipeline"].get("n"):
        figs["pipeline"] = pipeline_stages(results["pipeline"], outdir)
    pert = results["perturbations"]
    if pert:
        ms = [m for m in results["arguments"]["methods"] if any(isinstance(v.get(m), dict) and "success_rate" in v[m]
                                                               for v in pert.values())]
        if ms:
            figs["perturbations"] = perturbations(results, ms, outdir)
    return figs
