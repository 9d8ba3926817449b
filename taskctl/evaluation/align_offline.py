"""``taskctl eval align --offline``: the trained policy alone in the offline grid env.

From the same number of uniformly drawn start cells (the paper's offline numbers); a feeling
policy on a touch record from held-out starts off the nodes, moved through Align's step
schedule when ``--set Align.step_decay`` says so (as the trainer's ``env.eval_step_decay``
scores it). The offline envs are gymnasium's: this module needs the ``train`` extra.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from behaviors.align import AlignParams, Decoding, deployment_decoding
from taskctl.core import config
from taskctl.core.errors import ConfigError
from taskctl.core.metrics import wilson_interval
from taskctl.evaluation.methods import resolve_method
from taskctl.models import resolve
from taskctl.policy.weights import load_policy, read_manifest
from taskctl.training.evaluate import evaluate_offline
from taskctl.training.grid import load_grid
from taskctl.training.touch_env import evaluate_touch, touch_starts

#: The Align parameters the offline env replays (its step schedule, a DQN's revisit rule); the others act in the sim.
OFFLINE_ALIGN_KEYS = ("step_decay", "step_min_gain", "avoid_revisits")


def eval_align_offline(method: str, starts: int, seed: int, policy: str | None, grid: str,
                       align_overrides: dict[str, Any] | None = None, decode: Sequence[str] = ()) -> dict[str, Any]:
    """The policy alone in the offline env. On a touch record ``decode`` (or ``align_overrides``)
    may set Align's step schedule and a DQN's revisit rule: the policy scored as Align moves it."""
    if method == "spiral":
        raise ConfigError("eval align --offline: the offline grid env evaluates policies (ppo, dqn), not spiral")
    m = resolve_method(method, policy)
    over = dict(align_overrides or {})
    if decode:
        _, manifest = read_manifest(resolve(m.policy or ""))
        given = deployment_decoding(manifest, decode, Decoding())  # Align's own reader of the manifest
        if "schedule" in decode:
            over.update(step_decay=given.step_decay, step_min_gain=given.step_min_gain)
        if "revisits" in decode:
            over["avoid_revisits"] = True
    other = sorted(set(over) - set(OFFLINE_ALIGN_KEYS))
    if other:
        raise ConfigError(f"eval align --offline --set: {', '.join('Align.' + k for k in other)} acts in the physics "
                          f"sim only; the offline env replays Align's step schedule alone "
                          f"({', '.join('Align.' + k for k in OFFLINE_ALIGN_KEYS)})")
    params = config.build(AlignParams, {"method": m.align, **over}, source="eval align --set")
    g = load_grid(grid)
    pol = load_policy(resolve(m.policy or ""))
    if g.touched or pol.wrench_dim:
        if not (g.touched and pol.wrench_dim):
            raise ConfigError(f"eval align --offline: {'the grid' if not g.touched else 'the policy'} "
                              f"{'has no touch record' if not g.touched else 'reads the image alone'}; a feeling "
                              "policy is evaluated on a touch record (`taskctl sample --config configs/sample_touch.yaml`)")
        starts_m = touch_starts(g, starts, seed)  # held out: drawn off the nodes
        if params.avoid_revisits and pol.algo != "dqn":
            raise ConfigError(f"eval align --offline --set Align.avoid_revisits: ranks a DQN's actions; "
                              f"this is a {pol.algo} policy")
        tres = evaluate_touch(pol, g, starts=starts_m, step_decay=params.step_decay, step_min_gain=params.step_min_gain,
                              avoid_revisits=params.avoid_revisits, history=pol.history)
        return {"method": method, "mode": "offline", "starts": len(starts_m), "seed": seed, "held_out": True,
                "step_decay": params.step_decay, "step_min_gain": params.step_min_gain,
                "avoid_revisits": params.avoid_revisits,
                "success_rate": tres["success_rate"], "mean_steps": tres["mean_steps"], "ats": tres["ats"],
                "success_ci95": list(wilson_interval(tres["n_success"], tres["n_starts"])), "offline": tres}
    if over:
        raise ConfigError("eval align --offline --set: the paper's grid env moves by whole cells; Align's step "
                          "schedule applies on a touch record (`taskctl sample --config configs/sample_touch.yaml`)")
    rng = np.random.default_rng(seed)
    cells = g.start_cells()
    pick = [cells[i] for i in rng.choice(len(cells), size=min(starts, len(cells)), replace=False)]
    res = evaluate_offline(pol, g, starts=pick)
    return {"method": method, "mode": "offline", "starts": len(pick), "seed": seed,
            "success_rate": res["success_rate"], "mean_steps": res["mean_steps"], "ats": res["ats"],
            "offline": {k: v for k, v in res.items() if k != "failed_starts"}}
