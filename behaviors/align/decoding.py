"""What stands between the policy network and the servo, and where a policy's come from.

A policy's deployment settings (its step schedule, a DQN's revisit rule) are data in its
manifest (``decoding`` in manifest.json); :func:`deployment_decoding` is the one reader of them
that Align uses. The network itself loads through :func:`load_align_policy`, once per tree.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from taskctl.models import resolve
from taskctl.policy.actions import DEFAULT_STEP_FLOOR

if TYPE_CHECKING:
    from taskctl.policy.weights import AlignPolicy


@dataclass(frozen=True)
class Decoding:
    """What stands between the network's action and the servo: the step schedule (a factor on
    the offsets, shrunk at each reversal; 1 = off) and the DQN revisit rule. All off: the
    network's own action (the PPO's mean, the DQN's argmax) is what the arm executes."""

    step_decay: float = 1.0
    step_min_gain: float = DEFAULT_STEP_FLOOR
    avoid_revisits: bool = False

    @property
    def schedule(self) -> bool:
        return self.step_decay < 1.0

    def record(self) -> dict[str, Any]:
        """``{"schedule": {...} | None, "revisits": bool}``: for the JSON of an evaluation and a run's provenance."""
        return {"schedule": ({"step_decay": self.step_decay, "step_min_gain": self.step_min_gain}
                             if self.schedule else None), "revisits": self.avoid_revisits}

    def names(self) -> list[str]:
        return [n for n, on in (("schedule", self.schedule), ("revisits", self.avoid_revisits)) if on]


def deployment_decoding(manifest: Mapping[str, Any], decode: Sequence[str], base: Decoding) -> Decoding:
    """``base`` with the decodings ``decode`` names taken from the manifest's ``decoding``;
    ``KeyError`` (the missing names) when the manifest has not got them all."""
    given = manifest.get("decoding") or {}
    missing = [d for d in decode if not given.get(d)]
    if missing:
        raise KeyError(missing, sorted(given))
    decay, floor = base.step_decay, base.step_min_gain
    if "schedule" in decode:
        decay = float(given["schedule"]["step_decay"])
        floor = float(given["schedule"]["step_min_gain"])
    return Decoding(step_decay=decay, step_min_gain=floor, avoid_revisits=base.avoid_revisits or "revisits" in decode)


def load_align_policy(path: str, models: dict[str, Any]) -> AlignPolicy:
    """The policy in folder ``path``, loaded once per tree (``models`` is the tree's model cache)."""
    key = f"policy:{path}"
    if key not in models:
        from taskctl.policy.weights import load_policy  # the network (torch) when a tree loads one

        models[key] = load_policy(resolve(path))
    return models[key]


__all__ = ["Decoding", "deployment_decoding", "load_align_policy"]
