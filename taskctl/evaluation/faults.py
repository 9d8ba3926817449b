"""``taskctl eval faults``: the whole assembly under each injected fault, and once without.

For every fault config (``configs/faults/*.yaml``: the base run config plus a ``faults:``
section) and every seed, one whole assembly runs with the default task tree and its
recovery branches. Per fault the report gives the success rate (SUCCESS and the gear in
mesh), the recoveries the tree made (retry restarts and fallbacks, see
:class:`taskctl.run.injection.RecoveryCounter`), the peak contact force the safety monitor saw,
whether every run ended with the robot at rest, and any crash (an exception out of the
run: there should be none).

In another engine (``--backend mujoco``) each fault config's ``faults:`` section runs over that
engine's run config (``configs/gear_assembly_mujoco.yaml``) instead of the file's own ``base:``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import py_trees

from taskctl.core import yaml_io
from taskctl.core.errors import ConfigError
from taskctl.run.assembly import load_run_config, run_assembly

DEFAULT_BASE = Path("configs/gear_assembly.yaml")
DEFAULT_DIR = Path("configs/faults")
#: The fault-free run config of each engine (``--backend``).
BACKEND_BASES = {"pybullet": DEFAULT_BASE, "mujoco": Path("configs/gear_assembly_mujoco.yaml")}


def fault_configs(directory: Path, only: list[str] | None = None) -> list[Path]:
    """The fault configs in ``directory`` (sorted), optionally only those named in ``only``."""
    if not directory.is_dir():
        raise ConfigError(f"--faults {directory}: not a directory of fault configs")
    paths = sorted(directory.glob("*.yaml"))
    if only:
        known = {p.stem: p for p in paths}
        missing = [n for n in only if n not in known]
        if missing:
            raise ConfigError(f"--only {missing[0]!r}: no {missing[0]}.yaml in {directory}; "
                              f"allowed: {', '.join(sorted(known))}")
        paths = [known[n] for n in only]
    if not paths:
        raise ConfigError(f"--faults {directory}: no *.yaml fault configs found")
    return paths


def fault_section(path: Path) -> str:
    """A fault config's ``faults:`` section as a ``--set faults=...`` value (YAML flow)."""
    import yaml

    raw, _, _ = yaml_io.load_layered(path)
    if not isinstance(raw.get("faults"), dict):
        raise ConfigError(f"{path}: no faults: section to run over another engine's run config")
    return "faults=" + yaml.safe_dump(raw["faults"], default_flow_style=True, width=10**6).strip()


def run_one(path: Path, seed: int, onto: Path | None = None) -> dict[str, Any]:
    """One whole assembly of run config ``path`` at ``seed`` (``onto``: its faults over that run
    config instead); a crash is recorded, not raised."""

    py_trees.blackboard.Blackboard.clear()
    loaded = load_run_config(path, seed=seed) if onto is None else load_run_config(onto, (fault_section(path),),
                                                                                     seed=seed)
    t0 = time.perf_counter()
    try:
        s = run_assembly(loaded)
    except Exception as exc:  # the benchmark's job is to find these
        return {"seed": seed, "success": False, "crashed": True, "error": f"{type(exc).__name__}: {exc}",
                "wall_time_s": round(time.perf_counter() - t0, 2)}
    return {
        "seed": seed, "success": s["status"] == "SUCCESS" and bool(s["result"]["meshed"]), "crashed": False,
        "backend": s["provenance"]["world"]["backend"],
        "status": s["status"], "reason": s["reason"], "sim_time_s": s["sim_time_s"],
        "wall_time_s": s["wall_time_s"], "recoveries": s["recoveries"], "recovery_events": s["recovery_events"],
        "peak_force_n": s["peak_force_n"], "peak_contact_force_n": s.get("peak_contact_force_n"),
        "at_rest": s["at_rest"], "fault_events": s["fault_events"],
        "lateral_error_mm": s["result"]["lateral_error_mm"], "meshed": s["result"]["meshed"],
        "stages": {st["name"]: st["status"] for st in s["stages"]},
    }


def summarise(name: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(runs)
    ok = [r for r in runs if not r["crashed"]]
    return {
        "fault": name, "runs": n,
        "success_rate": round(sum(r["success"] for r in runs) / n, 4),
        "crashes": n - len(ok),
        "all_at_rest": all(r["at_rest"] for r in ok) and len(ok) == n,
        "recoveries_mean": round(sum(r["recoveries"] for r in ok) / len(ok), 3) if ok else None,
        "peak_force_n": max((r["peak_force_n"] or 0.0 for r in ok), default=None),
        # the simulator's contact force at the physics rate (the sensor's peak above can be an
        # injected glitch: the 45 N spike fault trips the limit with nothing touching hard)
        "peak_contact_force_n": max((r.get("peak_contact_force_n") or 0.0 for r in ok), default=None),
        "sim_time_s_mean": round(sum(r["sim_time_s"] for r in ok) / len(ok), 3) if ok else None,
        "reasons": sorted({r["reason"] for r in ok if r["reason"]}),
        "details": runs,
    }


def evaluate_faults(base: Path, directory: Path, seeds: int, only: list[str] | None = None,
                    log: Any = None, rebase: bool = False) -> dict[str, Any]:
    """Run ``base`` (no fault) and every fault config for seeds ``0 .. seeds-1``; ``rebase``:
    each fault config's ``faults:`` over ``base`` (another engine's run config)."""
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    configs = [("none", base)] + [(p.stem, p) for p in fault_configs(directory, only)]
    results = []
    for name, path in configs:
        runs = []
        for seed in range(seeds):
            r = run_one(path, seed, base if rebase and name != "none" else None)
            runs.append(r)
            if log is not None:
                log(f"{name:22s} seed {seed}: " + ("CRASH " + r["error"] if r["crashed"] else
                    f"{r['status']:7s} meshed={r['meshed']} recoveries={r['recoveries']} "
                    f"peak {r['peak_force_n']:.1f} N, {r['sim_time_s']:.1f} s sim"
                    + (f" ({r['reason']})" if r["reason"] else "")))
        results.append(summarise(name, runs))
    return {"base": str(base), "rebased": rebase, "seeds": seeds, "faults": results}


def table(res: dict[str, Any]) -> str:
    rows = [("fault", "success", "recoveries", "peak N (sensor)", "peak N (contact)", "at rest", "crashes")]
    for f in res["faults"]:
        rows.append((f["fault"], f"{f['success_rate'] * 100:.0f} %", f"{f['recoveries_mean']}",
                     f"{f['peak_force_n']:.1f}" if f["peak_force_n"] is not None else "-",
                     f"{f['peak_contact_force_n']:.1f}" if f.get("peak_contact_force_n") is not None else "-",
                     "yes" if f["all_at_rest"] else "NO", str(f["crashes"])))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows)
