"""One vocabulary of alignment methods for every evaluation.

A method is ``spiral`` (the paper's baseline, no policy) or the name of a shipped policy folder
(``ppo``, ``dqn``, ``ppo_touch``, ``dqn_touch``, ...: every folder under ``models/policies``
with a manifest). The policy folder says what it is: its manifest's ``algo`` is the Align
method, so a name and a folder can never disagree. ``--policy DIR`` runs another folder under
a method's name; a folder whose algorithm differs from the named method's is refused.

Decodings: what a hand-written rule adds between the network and the servo (the step
schedule, the DQN revisit rule; :class:`behaviors.align.Decoding`). ``policy_only`` means the
network alone: no decoding and no local search. A row with decodings names them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from taskctl.core.errors import ConfigError
from taskctl.models import MODELS_DIR, resolve
from taskctl.policy.weights import read_manifest, training_scene_seeds

SPIRAL = "spiral"
#: The decodings a row may name (Align's ``decode``).
DECODINGS = ("schedule", "revisits")


def shipped() -> dict[str, str]:
    """Method name -> policy folder (``models/policies/<name>``) for every shipped policy."""
    root = MODELS_DIR / "policies"
    return {d.name: f"models/policies/{d.name}" for d in sorted(root.iterdir())
            if d.is_dir() and (d / "manifest.json").is_file()}


def names() -> list[str]:
    return [SPIRAL, *shipped()]


@dataclass(frozen=True)
class Method:
    """A resolved method: its name, the Align method (the manifest's algo) and the policy folder."""

    name: str
    align: str  # "spiral", "ppo" or "dqn"
    policy: str | None
    training_cells: frozenset[int] = frozenset()
    manifest_decoding: tuple[str, ...] = ()  # the decodings its manifest offers

    @property
    def is_policy(self) -> bool:
        return self.policy is not None


def resolve_method(name: str, policy: str | None = None, *, flag: str = "--method") -> Method:
    """``name`` (and an overriding ``policy`` folder) -> :class:`Method`; ConfigError otherwise."""
    table = shipped()
    if name == SPIRAL:
        if policy is not None:
            raise ConfigError(f"{flag} spiral takes no policy folder (--policy {policy})")
        return Method(SPIRAL, SPIRAL, None)
    if name not in table:
        raise ConfigError(f"{flag} {name!r}: not a method; choose from {', '.join(names())} "
                          f"(spiral, or a policy folder under models/policies)")
    folder = policy or table[name]
    _, manifest = read_manifest(resolve(folder))
    algo = str(manifest["algo"])
    if policy is not None:
        _, named = read_manifest(resolve(table[name]))
        if named["algo"] != algo:
            raise ConfigError(f"{flag} {name} is a {named['algo']} policy but --policy {policy} holds a {algo} "
                              f"policy (its manifest's algo); name a {algo} method or another folder")
    decoding = manifest.get("decoding") or {}
    return Method(name, algo, folder, training_scene_seeds(manifest),
                  tuple(d for d in DECODINGS if decoding.get(d)))


def parse_decode(text: str | None, method: Method, *, flag: str = "--decode") -> tuple[str, ...]:
    """``schedule,revisits`` (or ``manifest``: every decoding the policy's manifest offers) -> names."""
    if not text:
        return ()
    if not method.is_policy:
        raise ConfigError(f"{flag} {text}: decodings act on a policy's actions; {method.name} has none")
    if text == "manifest":
        return method.manifest_decoding
    out = tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    bad = [t for t in out if t not in DECODINGS]
    if bad:
        raise ConfigError(f"{flag} {text}: unknown decoding {', '.join(bad)}; choose from "
                          f"{', '.join(DECODINGS)} or 'manifest'")
    missing = [t for t in out if t not in method.manifest_decoding]
    if missing:
        raise ConfigError(f"{flag} {text}: the policy {method.policy} has no {', '.join(missing)} decoding in its "
                          f"manifest (it has: {', '.join(method.manifest_decoding) or 'none'})")
    return out


def cells_seen(method: Method, scene_seeds: Sequence[int]) -> int:
    """How many of an evaluation's cells are cells the method's policy was trained or chosen on."""
    return sum(int(s) in method.training_cells for s in scene_seeds)


def decoding_of(trials: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The decoding every trial ran with (they share one); None for the spiral's."""
    found = {repr(t.get("decoding")) for t in trials if t.get("decoding") is not None}
    if len(found) > 1:
        raise AssertionError(f"the trials of one row ran with different decodings: {sorted(found)}")
    return next((t["decoding"] for t in trials if t.get("decoding") is not None), None)
