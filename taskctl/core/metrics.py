"""The paper's evaluation metrics: success rate, time statistics, traveling score (ATS).

``T_score = L_traj / |P_target - P_start|`` (the paper's traveling score): the length of
the travelled x/y path divided by the straight-line distance from its start to the target;
1 is a straight line. ATS is its mean over the successful trials.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Trial:
    """One alignment trial: success, the x/y path travelled (metres), target, duration (s)."""

    success: bool
    path_xy: Sequence[Sequence[float]] | np.ndarray
    target_xy: tuple[float, float] = (0.0, 0.0)
    time: float | None = None


def path_length(path_xy: Sequence[Sequence[float]] | np.ndarray) -> float:
    """Sum of the segment lengths of an (N, 2) path (metres)."""
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def traveling_score(
    path_xy: Sequence[Sequence[float]] | np.ndarray, target_xy: Sequence[float] = (0.0, 0.0)
) -> float:
    """``L_traj / |P_target - P_start|`` with ``P_start = path_xy[0]``.

    Raises ValueError when the start is on the target (the score is undefined there).
    """
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        raise ValueError("traveling_score: empty path")
    straight = float(np.linalg.norm(np.asarray(target_xy, dtype=np.float64) - p[0]))
    if straight <= 1e-12:
        raise ValueError("traveling_score: the path starts on the target; the score is undefined")
    return path_length(p) / straight


def _get(trial: Trial | Mapping[str, Any], key: str, default: Any = None) -> Any:
    if isinstance(trial, Mapping):
        return trial.get(key, default)
    return getattr(trial, key, default)


def success_rate(trials: Iterable[Trial | Mapping[str, Any] | bool]) -> float:
    """Fraction of successful trials (accepts Trials, mappings with ``success``, or bools)."""
    flags = [bool(t) if isinstance(t, bool | np.bool_) else bool(_get(t, "success")) for t in trials]
    if not flags:
        raise ValueError("success_rate: no trials")
    return sum(flags) / len(flags)


def ats(trials: Iterable[Trial | Mapping[str, Any]]) -> float | None:
    """Average traveling score over the successful trials; None if none succeeded.

    Each trial gives ``success``, ``path_xy`` and ``target_xy`` (default the origin).
    """
    scores = [
        traveling_score(_get(t, "path_xy"), _get(t, "target_xy", (0.0, 0.0)))
        for t in trials
        if _get(t, "success")
    ]
    return float(np.mean(scores)) if scores else None


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a success rate (95 % for the default ``z``).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 % or 100 %:
    20/20 gives (0.839, 1.0), the honest statement that 20 trials cannot show more than ~84 %.
    """
    if n <= 0:
        raise ValueError("wilson_interval: no trials")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: {successes} successes out of {n}")
    phat = successes / n
    denom = 1.0 + z * z / n
    centre = (phat + z * z / (2 * n)) / denom
    half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def time_stats(
    times: Iterable[float], *, confidence: float = 0.95, n_boot: int = 10_000, seed: int = 0
) -> dict[str, float]:
    """Mean, median, 95th percentile and a seeded bootstrap CI of the mean (seconds).

    The CI is the percentile bootstrap of the mean over ``n_boot`` resamples; keys
    ``ci95_low``/``ci95_high`` hold it (at ``confidence``, 0.95 by default).
    """
    t = np.asarray(list(times), dtype=np.float64)
    if t.size == 0:
        raise ValueError("time_stats: no times")
    if not np.all(np.isfinite(t)):
        raise ValueError("time_stats: times must be finite")
    if not 0.0 < confidence < 1.0:
        raise ValueError("time_stats: confidence must be in (0, 1)")
    rng = np.random.default_rng(seed)
    if t.size > 1:
        idx = rng.integers(0, t.size, size=(n_boot, t.size))
        means = t[idx].mean(axis=1)
        alpha = (1.0 - confidence) / 2.0
        low, high = np.quantile(means, [alpha, 1.0 - alpha])
    else:
        low = high = t[0]
    return {
        "n": int(t.size),
        "mean": float(t.mean()),
        "median": float(np.median(t)),
        "p95": float(np.quantile(t, 0.95)),
        "ci95_low": float(low),
        "ci95_high": float(high),
    }


def finite_or_none(x: float | None) -> float | None:
    """``x`` if finite else None (keeps metric dicts strict JSON)."""
    return None if x is None or not math.isfinite(x) else float(x)
