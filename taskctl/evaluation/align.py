"""``taskctl eval align``: stage 2 from many starts, in the physics sim or the offline grid.

Physics sim (the paper's "real world"): the gear is grasped once and the simulation state
saved; each trial restores it, puts the gear over a start point (offset from the TRUE peg
axis, drawn uniformly over the grid region), descends until the contact force (the real
``ApproachUntilForce``) and runs the real ``Align`` behaviour within the paper's 50 s
budget. Success: the behaviour reports the drop and the simulator agrees the bore is on the
peg (its bore within the play of the axis, below the peg's top). Time: simulated seconds of the alignment. Path: the x/y set-points it visited, for the
traveling score T = L_traj / |P_target - P_start|.

Starts are drawn over the grid's x/y extent, but only where the gear can rest on the peg's
top (within ``reach`` of its axis): farther out the 20-tooth gear misses the peg entirely
and there is no stage 2 to evaluate (the corners of a 30 x 35 mm grid are up to 23 mm out).

Offline (``--offline``): :mod:`taskctl.evaluation.align_offline`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from behaviors.align import AlignParams
from taskctl.core import config, yaml_io
from taskctl.core.errors import ConfigError, shown
from taskctl.core.metrics import Trial, ats, time_stats, wilson_interval
from taskctl.evaluation.methods import Method, cells_seen, decoding_of, resolve_method
from taskctl.evaluation.perturbations import Perturbation, for_trial
from taskctl.trials.stage2 import (
    BUDGET_S,
    PIPELINE_CONFIG,
    CellTrials,
    Stage1,
    cell_seed,
    draw_starts,
    slid_off,
)


def summarise(method: str, trials: list[dict[str, Any]], extra: dict[str, Any] | None = None) -> dict[str, Any]:

    ts = [Trial(success=t["success"], path_xy=np.asarray(t["path_mm"]) if t["path_mm"] else np.zeros((0, 2)),
                time=t["time_s"]) for t in trials]
    good = [t for t in ts if t.success and len(t.path_xy) >= 2 and np.linalg.norm(t.path_xy[0]) > 1e-6]
    stats = time_stats([t["time_s"] for t in trials])
    n_ok = sum(bool(t["success"]) for t in trials)
    measured = [t["measured_ats"] for t in trials if t["success"] and t.get("measured_ats") is not None]
    ci = wilson_interval(n_ok, len(trials)) if trials else (0.0, 1.0)
    found: dict[str, int] = {}
    for t in trials:
        if t["success"]:
            key = str(t.get("found_by"))
            found[key] = found.get(key, 0) + 1
    avoided = [int(t.get("revisits_avoided", 0)) for t in trials]
    scheduled = [int(t.get("scheduled_steps", 0)) for t in trials]
    return {"method": method, "starts": len(trials), "found_by": found,
            "revisits_avoided": {"steps": sum(avoided), "trials": sum(a > 0 for a in avoided)},
            "scheduled_steps": {"steps": sum(scheduled), "trials": sum(a > 0 for a in scheduled)},
            "success_rate": round(n_ok / max(len(trials), 1), 4),
            "success_ci95": [round(ci[0], 4), round(ci[1], 4)],
            "ats_measured": round(float(np.mean(measured)), 4) if measured else None,
            "time_s": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in stats.items()},
            "ats": None if not good else round(float(ats(good) or 0.0), 4), **(extra or {}), "trials": trials}


def eval_align_sim(method: str, starts: int, seed: int, policy: str | None = None,
                   progress: bool = True, *, align_overrides: dict[str, Any] | None = None,
                   backend: dict[str, Any] | None = None, perturb: Perturbation | None = None,
                   world: str = "realistic", policy_only: bool = False,
                   decode: Sequence[str] = (), budget_s: float = BUDGET_S,
                   run_config: str = PIPELINE_CONFIG) -> dict[str, Any]:
    """``starts`` trials of ``method`` (:mod:`taskctl.evaluation.methods`) in the physics sim,
    each in its own held-out cell (:class:`~taskctl.trials.stage2.CellTrials`).

    ``policy_only``: the network's own actions alone (no decoding, no local search); ``decode``:
    the named decodings from the policy's manifest (a row of its own, beside the raw one);
    ``align_overrides``: further AlignParams keys; ``backend``: changes to the pipeline's cell
    (``run_config``'s backend: ``configs/gear_assembly.yaml``, or another engine's); ``perturb``: a change to the cell
    (:mod:`taskctl.evaluation.perturbations`), its scene part in the backend and its per-trial
    part installed from the trial's cell seed, as eval paper does.
    """
    from tqdm import tqdm

    m = resolve_method(method, policy)
    overrides = {**align_settings(m, policy_only=policy_only, decode=decode), **(align_overrides or {})}
    settings = dict(backend or {})
    label = ""
    if perturb is not None:
        scene = perturb.backend()
        clash = sorted(set(scene) & set(settings))
        if clash:
            raise ConfigError(f"--perturb {perturb.key}: it sets the backend's {', '.join(clash)} already given")
        settings.update(scene)
        label = perturb.key
    runner = CellTrials(Stage1.from_run_config(run_config), world=world, backend=settings)

    def one(i: int, start: np.ndarray) -> dict[str, Any]:
        cs = cell_seed(seed, i, label)
        return runner.trial(m.align, m.policy, overrides, (float(start[0]), float(start[1])), cs, budget_s,
                            stop=slid_off, per_trial=lambda system: for_trial(perturb, system, cs))

    try:
        wall0 = time.perf_counter()
        trials = [one(i, s) for i, s in enumerate(tqdm(draw_starts(starts, seed), desc=f"align {method}",
                                                        unit="trial", disable=not progress))]
        scene_seeds = [int(t["cell"]["scene_seed"]) for t in trials]
        extra = {"mode": "sim", "seed": seed, "policy": m.policy, "align_method": m.align, "budget_s": budget_s,
                 "wall_time_s": round(time.perf_counter() - wall0, 2), "cells_built_s": round(runner.built_s, 2),
                 "perturb": perturb.key if perturb else None, "backend": runner.backend,
                 "policy_only": policy_only, "decoding": decoding_of(trials),
                 "cells": "held out: each trial in the cell of its own seed (scene seed = cell_seed(seed, i))",
                 "cells_seen_in_training": cells_seen(m, scene_seeds),
                 "stage1_failures": sum(bool(t.get("stage1_failed")) for t in trials),
                 "world": runner.world, "align_overrides": overrides,
                 "camera_resolution": runner.backend.get("camera", {}).get("resolution", "native")}
        return summarise(method, trials, extra)
    finally:
        runner.close()


def align_settings(m: Method, *, policy_only: bool, decode: Sequence[str] = ()) -> dict[str, Any]:
    """The AlignParams of a row: ``policy_only`` (the network alone: no local search, no
    decoding) or assisted (Align's local search); ``decode`` the manifest's decodings it names."""
    if not m.is_policy:
        if decode:
            raise ConfigError(f"--decode: the {m.name} method has no policy to decode")
        return {}
    out: dict[str, Any] = {"decode": list(decode)} if decode else {}
    if policy_only:
        out["local_search"] = False
    return out


def node_overrides(items: Sequence[str], node: str = "Align") -> dict[str, Any]:
    """``--set NODE.key=value`` items into a parameter mapping for ``node`` (YAML values,
    ``_mm``/``_deg`` suffixes as in task files); any other node is a ConfigError."""
    out: dict[str, Any] = {}
    for item in items:
        parts, value = yaml_io.parse_override(item)
        if len(parts) != 2 or parts[0] != node:
            raise ConfigError(f"--set {item!r}: eval align takes {node}.KEY=VALUE (a parameter of the "
                              f"{node} behaviour, e.g. --set {node}.micro_radius_mm=2)")
        known = {f.name for f in dataclasses.fields(AlignParams)}
        spelled = {f + u for f in known for u in yaml_io.UNIT_SUFFIXES}
        if parts[1] not in known | spelled:
            raise ConfigError(f"--set {shown(item)}: {node} has no parameter {shown(parts[1])!r}; its parameters: "
                              f"{', '.join(sorted(known))}{config.did_you_mean(parts[1], sorted(known))}")
        if parts[1] in known and config.field_unit(AlignParams, parts[1]) in config.YAML_UNIT:
            raise ConfigError(f"--set {shown(item)}: {config._bare_key_message(node + '.' + parts[1], parts[1], value, config.field_unit(AlignParams, parts[1]))}")
        out[parts[1]] = value
    return out
