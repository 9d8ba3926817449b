"""The offline touch environment: the grid world over a touch record (grid format 2).

A touch record (``taskctl sample`` with ``touch: true``) holds, at every node of the paper's
1 mm grid and of a 0.1 mm grid within 1 mm of the taught centre, what a feeling policy gets
at one of its steps: the wrist image and the wrench with the gear set down on the peg top
under the push, and whether the bore dropped over the peg there.

Unlike :class:`~taskctl.training.offline_env.OfflineGridEnv` the state is a continuous x/y
offset from the taught centre. The observation is the record of the nearest node (the fine
grid's where the state lies within it, else the coarse grid's): ``{"image": uint8 (H, W, 3),
"wrench": float32 (6,)}`` (:func:`taskctl.policy.observation.wrench_features`). Success is
the real play, not a cell: the state lies within ``play`` (0.15 mm, the bore's radial play)
of the hole the record itself locates, the centroid of the fine nodes where the bore dropped.

Actions (:mod:`taskctl.policy.actions`): DQN's discrete table ``fine`` (+-0.2, +-1, +-5 mm
along x, then y; a 0.2 mm lattice reaches within 0.14 mm of any point) or ``fine01``
(+-0.1, +-0.5, +-2, +-6 mm: about seven lattice points within the play), or PPO's continuous
step scaled to +-``max_step``. Reward: the paper's normalised Manhattan distance term each
step (continuous), 1 on success, the distance term minus ``beta`` when a step leaves the grid
or sets the gear down beside the peg (a coarse node where it sank past the peg top: in the
cell it would land there, a failure), and the episode ends, the state staying where it was;
truncation after ``max_steps``. With ``progress`` > 0 each step that stays on the grid also
earns ``progress`` per millimetre it closed on the hole (``gamma * phi(s') - phi(s)`` with
``phi = -progress * distance / 1 mm``, potential-based on every move that stays on the grid;
the step that leaves it keeps the paper's penalty alone):
the paper's term moves by about 0.003 over a 0.2 mm step, too little for a discrete policy's
value estimates to tell the fine moves apart. With ``travel`` > 0 each step also pays
``travel`` per millimetre it moved the gear (the path a traveling score divides by the straight
distance): a walk that overshoots and comes back, or creeps, costs more than a straight one.
With ``history`` the observation's ``wrench`` also carries the episode's last step
(:func:`~taskctl.policy.observation.history_features`: zeros at the first, then the offset the
last action moved the gear, over 5 mm), so the policy can shrink its steps after a reversal
itself instead of a hand-written schedule doing it (``wrench`` is then (8,)).

Starts are drawn uniformly over the grid's region where the gear rests on the peg top, at
least ``min_start`` from the hole (off the nodes: every start is a held-out position); with
``near_starts`` > 0 that fraction of the training episodes starts within ``near_radius`` of
the hole instead (a curriculum for the fine approach; the evaluations keep the uniform draw). Augmentation (seeded): Gaussian pixel
noise and wrench noise (``wrench_noise`` N on each force axis, and that force's moment at
0.1 m on each torque axis: the touch-to-touch spread of the readings at one place, measured
in the cell at about 0.1 N and 0.01 N m, is far above the sensor's own noise).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from taskctl.core.errors import DatasetError
from taskctl.core.metrics import ats
from taskctl.policy.actions import (
    CURVES,
    DEFAULT_MAX_STEP,
    DEFAULT_STEP_FLOOR,
    FEELING_TABLES,
    ActionMode,
    StepSchedule,
    action_to_offset,
    discrete_offsets,
    pick_unvisited,
)
from taskctl.policy.observation import (
    HISTORY_DIM,
    WRENCH_DIM,
    WRENCH_SCALE,
    history_features,
    with_history,
    wrench_features,
)
from taskctl.training.evaluate import episode_counts, lockstep
from taskctl.training.grid import GridData

DEFAULT_MAX_STEPS = 30
DEFAULT_BETA = 10.0
PLAY = 0.00015  # m, the bore's radial play on the peg
MIN_START = 0.0005  # m
TORQUE_LEVER = 0.1  # m: the wrench noise's torque is its force's at this lever (contact to wrist)


class TouchRecord:
    """Lookups over a touch record: observation at an offset, the hole, the region."""

    def __init__(self, grid: GridData, play: float = PLAY) -> None:
        if not grid.touched:
            raise DatasetError("the grid holds no touch record (sample it with `touch: true`, grid format 2)")
        assert grid.wrench is not None and grid.dropped is not None and grid.fine is not None
        self.grid, self.fine, self.play = grid, grid.fine, float(play)
        if self.fine.half_extent < grid.pitch / 2:
            raise DatasetError(f"the touch record's fine grid reaches {self.fine.half_extent * 1e3:.2f} mm from the "
                               f"centre, less than half the {grid.pitch * 1e3:.1f} mm pitch: between them the "
                               "nearest coarse node is the centre's (sample with fine_half >= pitch / 2)")
        drops = np.argwhere(self.fine.dropped)
        if len(drops) == 0:
            raise DatasetError("the touch record's fine grid has no node where the bore dropped: the hole is not "
                               "within it (re-teach the peg, or widen fine_half)")
        r0, c0 = self.fine.centre
        p = self.fine.pitch
        self.hole = np.array([(drops[:, 1] - c0).mean() * p, (drops[:, 0] - r0).mean() * p])
        tr, tc = grid.target_rc
        self.x_range = (-(tc + 0.5) * grid.pitch, (grid.n_cols - tc - 0.5) * grid.pitch)
        self.y_range = (-(tr + 0.5) * grid.pitch, (grid.n_rows - tr - 0.5) * grid.pitch)
        self.span = np.array([grid.n_cols * grid.pitch, grid.n_rows * grid.pitch])
        self._coarse_w = np.array([wrench_features(w[:3], w[3:]) for w in grid.wrench.reshape(-1, 6)]).reshape(
            grid.n_rows, grid.n_cols, WRENCH_DIM)
        self._fine_w = np.array([wrench_features(w[:3], w[3:]) for w in self.fine.wrench.reshape(-1, 6)]).reshape(
            *self.fine.dropped.shape, WRENCH_DIM)

    def missed(self, xy: np.ndarray) -> bool:
        """Set down here the gear misses the peg (a coarse node beyond the fine grid where it sank
        past the peg top): in the cell it would land beside the peg, a failure."""
        if self.fine.node_of(float(xy[0]), float(xy[1])) is not None:
            return False
        cell = self.grid.nearest_cell(float(xy[0]), float(xy[1]))
        return cell is None or bool(self.grid.dropped[cell])  # type: ignore[index]

    def inside(self, xy: np.ndarray) -> bool:
        return bool(self.x_range[0] <= xy[0] < self.x_range[1] and self.y_range[0] <= xy[1] < self.y_range[1])

    def success(self, xy: np.ndarray) -> bool:
        return bool(math.dist(xy, self.hole) <= self.play)

    def observe(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(image, wrench features) of the node nearest to ``xy`` (fine grid first)."""
        node = self.fine.node_of(float(xy[0]), float(xy[1]))
        if node is not None:
            return self.fine.images[node], self._fine_w[node]
        cell = self.grid.nearest_cell(float(xy[0]), float(xy[1]))
        assert cell is not None, f"offset {xy} is off the grid"
        return self.grid.images[cell], self._coarse_w[cell]

    def distance_term(self, xy: np.ndarray) -> float:
        d = np.abs(np.asarray(xy) - self.hole) / self.span
        return -float(d.sum()) / 2.0

    def draw_start(self, rng: np.random.Generator, min_start: float = MIN_START, near: float = 0.0) -> np.ndarray:
        """A start uniform over the region where the gear rests on the peg top (or, ``near`` > 0,
        uniform over the disc of that radius about the hole), ``min_start`` or more from the hole."""
        while True:
            if near > 0:
                r, a = near * math.sqrt(rng.uniform()), rng.uniform(0.0, 2 * math.pi)
                xy = self.hole + (r * math.cos(a), r * math.sin(a))
            else:
                xy = np.array([rng.uniform(*self.x_range), rng.uniform(*self.y_range)])
            if math.dist(xy, self.hole) >= min_start and self.inside(xy) and not self.missed(xy):
                return xy


class TouchGridEnv(gym.Env[dict[str, np.ndarray], Any]):
    """Gymnasium env over one or more :class:`TouchRecord` (see the module doc).

    ``grid`` may be a list of records sampled in different cells (each its own calibration
    residuals, fixture and sensor-noise draw): each episode replays one, drawn at random, so
    the policy meets the spread of real cells rather than one cell's images. ``jitter_px``
    shifts each image by up to that many pixels (seeded); ``rotate`` (rad) turns an episode's
    images by an angle drawn uniformly within +-``rotate`` (seeded).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, grid: GridData | Sequence[GridData], *, action_mode: ActionMode = "discrete",
                 max_steps: int = DEFAULT_MAX_STEPS, beta: float = DEFAULT_BETA, max_step: float = DEFAULT_MAX_STEP,
                 noise_std: float = 0.0, wrench_noise: float = 0.0, jitter_px: int = 0, play: float = PLAY,
                 near_starts: float = 0.0, near_radius: float = 0.002, torque_lever: float = TORQUE_LEVER,
                 progress: float = 0.0, gamma: float = 0.99, table: str = "fine", rotate: float = 0.0,
                 travel: float = 0.0, curve: str = "linear", history: bool = False,
                 render_mode: str | None = None) -> None:
        if action_mode not in ("discrete", "continuous"):
            raise ValueError(f"action_mode must be 'discrete' or 'continuous', got {action_mode!r}")
        if max_steps < 1 or max_step <= 0 or beta < 0 or noise_std < 0 or wrench_noise < 0 or play <= 0:
            raise ValueError("max_steps >= 1, max_step > 0, beta >= 0, noise_std >= 0, wrench_noise >= 0, play > 0")
        if not 0.0 <= near_starts <= 1.0 or near_radius <= MIN_START:
            raise ValueError(f"near_starts in [0, 1] and near_radius > {MIN_START} m required")
        self.near_starts, self.near_radius = float(near_starts), float(near_radius)
        if torque_lever <= 0:
            raise ValueError("torque_lever > 0 required")
        if progress < 0 or not 0.0 < gamma <= 1.0:
            raise ValueError("progress >= 0 and gamma in (0, 1] required")
        self.progress, self.gamma = float(progress), float(gamma)
        if travel < 0:
            raise ValueError("travel >= 0 required")
        if curve not in CURVES:
            raise ValueError(f"curve must be one of {', '.join(CURVES)}, got {curve!r}")
        self.travel, self.curve = float(travel), curve
        self.history = bool(history)
        self._last: tuple[float, float] | None = None
        if table not in FEELING_TABLES:
            raise ValueError(f"table must be one of {', '.join(FEELING_TABLES)}, got {table!r}")
        self.table = table
        self.torque_lever = float(torque_lever)
        if not 0.0 <= rotate <= math.pi / 4:
            raise ValueError(f"rotate must be in [0, pi/4] rad, got {rotate}")
        self.rotate, self._angle = float(rotate), 0.0
        grids = [grid] if isinstance(grid, GridData) else list(grid)
        if not grids:
            raise ValueError("TouchGridEnv: no touch record")
        self.records = [TouchRecord(g, play) for g in grids]
        shapes = {g.image_shape for g in grids}
        if len(shapes) != 1:
            raise DatasetError(f"TouchGridEnv: the records' images differ in size ({sorted(shapes)})")
        self.record = self.records[0]
        self.jitter_px = int(jitter_px)
        if self.jitter_px < 0:
            raise ValueError("jitter_px >= 0 required")
        self.action_mode: ActionMode = action_mode
        self.max_steps, self.beta, self.max_step = int(max_steps), float(beta), float(max_step)
        self.noise_std, self.wrench_noise = float(noise_std), float(wrench_noise)
        self.render_mode = render_mode
        h, w, _ = grids[0].image_shape
        self.observation_space = gym.spaces.Dict({  # type: ignore[assignment]
            "image": gym.spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8),
            "wrench": gym.spaces.Box(-np.inf, np.inf, shape=(WRENCH_DIM + (HISTORY_DIM if self.history else 0),),
                                     dtype=np.float32)})
        self.action_space: gym.spaces.Space[Any] = (
            gym.spaces.Discrete(len(discrete_offsets(table))) if action_mode == "discrete"
            else gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32))
        self._xy = np.zeros(2)
        self._path: list[tuple[float, float]] = []
        self._steps = 0

    def action_to_offset(self, action: Any) -> tuple[float, float]:
        return action_to_offset(action, self.action_mode, self.max_step, table=self.table, curve=self.curve)

    def _obs(self) -> dict[str, np.ndarray]:
        img, w = self.record.observe(self._xy)
        if self._angle:
            img = rotate_image(img, self._angle)
        if self.jitter_px:
            j = self.jitter_px
            sy, sx = (int(v) for v in self.np_random.integers(-j, j + 1, size=2))
            h, wd, _ = img.shape
            img = np.pad(img, ((j, j), (j, j), (0, 0)), mode="edge")[j + sy: j + sy + h, j + sx: j + sx + wd]
        if self.noise_std:
            noisy = img.astype(np.float32) + self.np_random.normal(0.0, self.noise_std, img.shape)
            img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        else:
            img = np.array(img, dtype=np.uint8, copy=True)
        w = np.array(w, dtype=np.float32, copy=True)
        if self.wrench_noise:
            # N, and its moment about the wrist through the ~0.1 m from the contact to the sensor:
            # measured, two touches at one place differ by about 0.1 N and 0.01 N m
            sigma = self.wrench_noise * np.r_[np.ones(3), np.full(3, self.torque_lever)] / WRENCH_SCALE
            w = (w + self.np_random.normal(0.0, 1.0, WRENCH_DIM) * sigma).astype(np.float32)
        if self.history:
            w = with_history(w, self._last)
        return {"image": img, "wrench": w}

    def _info(self, out: bool = False) -> dict[str, Any]:
        return {"offset": (float(self._xy[0]), float(self._xy[1])), "path": list(self._path),
                "out_of_bounds": out, "is_success": self.record.success(self._xy)}

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        opts = options or {}
        self.record = self.records[int(opts.get("record", self.np_random.integers(len(self.records))))]
        # a view turned about the optical axis for the whole episode (a platform's yaw error, a camera turned on its mount)
        self._angle = float(self.np_random.uniform(-self.rotate, self.rotate)) if self.rotate else 0.0
        start = opts.get("start")
        if start is None:
            near = self.near_radius if self.np_random.uniform() < self.near_starts else 0.0
            self._xy = self.record.draw_start(self.np_random, near=near)
        else:
            self._xy = np.array([float(start[0]), float(start[1])])
            if not self.record.inside(self._xy):
                raise ValueError(f"start {self._xy.tolist()} m is outside the grid's region")
        self._path, self._steps, self._last = [(float(self._xy[0]), float(self._xy[1]))], 0, None
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        dx, dy = self.action_to_offset(action)
        self._steps += 1
        self._last = (dx, dy)
        new = self._xy + (dx, dy)
        rec = self.record
        if not rec.inside(new) or rec.missed(new):  # off the grid, or beside the peg: the episode fails
            return self._obs(), rec.distance_term(new) - self.beta, True, False, self._info(True)
        shaping = self._shaping(self._xy, new) - self.travel * math.hypot(dx, dy) / 1e-3
        self._xy = new
        self._path.append((float(new[0]), float(new[1])))
        if rec.success(new):
            return self._obs(), 1.0 + shaping, True, False, self._info()
        truncated = self._steps >= self.max_steps
        return self._obs(), rec.distance_term(new) + shaping, False, truncated, self._info()

    def _shaping(self, old: np.ndarray, new: np.ndarray) -> float:
        """The potential-based progress term, ``gamma * phi(new) - phi(old)``."""
        if not self.progress:
            return 0.0
        hole = self.record.hole
        return self.progress * (math.dist(old, hole) - self.gamma * math.dist(new, hole)) / 1e-3

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        return np.array(self.record.observe(self._xy)[0], copy=True) if self.render_mode == "rgb_array" else None


def rotate_image(img: np.ndarray, angle: float) -> np.ndarray:
    """``img`` (H, W, C) uint8 turned by ``angle`` rad about its centre, bilinear, the border's
    pixels repeated where the turned view reaches past the frame."""
    h, w = img.shape[:2]
    cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    c, s = math.cos(angle), math.sin(angle)
    # the source pixel of each output pixel: the inverse turn
    sx = c * (xx - cx) + s * (yy - cy) + cx
    sy = -s * (xx - cx) + c * (yy - cy) + cy
    sx, sy = np.clip(sx, 0, w - 1), np.clip(sy, 0, h - 1)
    x0, y0 = np.floor(sx).astype(int), np.floor(sy).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (sx - x0)[..., None], (sy - y0)[..., None]
    f = img.astype(np.float64)
    out = (f[y0, x0] * (1 - fx) * (1 - fy) + f[y0, x1] * fx * (1 - fy) + f[y1, x0] * (1 - fx) * fy
           + f[y1, x1] * fx * fy)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def touch_starts(grid: GridData, n: int, seed: int) -> np.ndarray:
    """``n`` held-out starts (m), off the nodes, drawn as the env draws them."""
    rec = TouchRecord(grid)
    rng = np.random.default_rng(seed)
    return np.array([rec.draw_start(rng) for _ in range(n)]).reshape(n, 2)


def evaluate_touch(predictor: Any, grid: GridData, *, starts: Sequence[Sequence[float]] | np.ndarray,
                   max_steps: int = DEFAULT_MAX_STEPS, play: float = PLAY, batch_size: int = 512,
                   step_decay: float = 1.0, step_min_gain: float = DEFAULT_STEP_FLOOR,
                   avoid_revisits: bool = False, history: bool = False) -> dict[str, Any]:
    """Deterministic episodes from ``starts`` (m) in lock-step with batched inference.

    ``step_decay`` < 1 moves each episode by its offsets through Align's step-size schedule
    (:class:`~taskctl.policy.actions.StepSchedule`, down to ``step_min_gain``): the policy as it
    is deployed; 1 = its offsets as they are. ``avoid_revisits`` (a DQN: ``predictor`` has
    ``ranked_offsets_batch``) takes, as Align's rule of that name does, the policy's best offset
    that does not return to a point the episode was at (:func:`~taskctl.policy.actions.pick_unvisited`).

    ``history``: the policy reads its last step after the wrench (a policy trained with
    ``env.history``): each episode's last offset as the gear moved it, zeros at its first step.

    ``predictor.predict_batch({"image": (N, H, W, 3), "wrench": (N, 6)})`` -> (N, 2) offsets (m)
    (``wrench`` (N, 8) with ``history``).
    Returns ``success_rate``, ``n_starts``, ``n_success``, ``n_out_of_bounds``, ``n_timeout``,
    ``mean_steps`` (successes), ``ats`` (path length over the straight distance to the hole),
    ``median_final_error_mm`` (failures: how far from the hole they ended).
    """
    rec = TouchRecord(grid, play)
    xy = np.asarray(starts, dtype=np.float64).reshape(-1, 2).copy()
    n = len(xy)
    if n == 0:
        raise ValueError("evaluate_touch: no starts")
    paths = [[tuple(p)] for p in xy]
    schedules = [StepSchedule(step_decay, step_min_gain) for _ in range(n)]
    last: list[tuple[float, float] | None] = [None] * n

    def observe(idx: np.ndarray) -> dict[str, np.ndarray]:
        obs = [rec.observe(xy[i]) for i in idx]
        wrench = np.stack([o[1] for o in obs])
        if history:
            wrench = np.concatenate([wrench, np.stack([history_features(last[i]) for i in idx])], axis=1)
        return {"image": np.stack([o[0] for o in obs]), "wrench": wrench.astype(np.float32)}

    class Ranked:
        def predict_batch(self, obs: Any, deterministic: bool = True) -> np.ndarray:
            return np.asarray(predictor.ranked_offsets_batch(obs))

    def advance(i: int, d: np.ndarray) -> str | None:
        if d.ndim == 2:  # ranked (avoid_revisits)
            here = (float(xy[i][0]), float(xy[i][1]))
            d = d[pick_unvisited(d, here, paths[i], schedules[i])]
        step = schedules[i]((float(d[0]), float(d[1])))
        last[i] = step
        new = xy[i] + step
        if not rec.inside(new) or rec.missed(new):
            return "out"
        xy[i] = new
        paths[i].append((float(new[0]), float(new[1])))
        return "success" if rec.success(new) else None

    solved = np.array([rec.success(p) for p in xy], dtype=bool)
    if avoid_revisits and not hasattr(predictor, "ranked_offsets_batch"):
        raise ValueError("evaluate_touch: avoid_revisits needs a policy that ranks its actions (a DQN)")
    pred = Ranked() if avoid_revisits else predictor
    success, out, steps = lockstep(solved, pred, observe, advance, max_steps=max_steps, batch_size=batch_size)
    hole = (float(rec.hole[0]), float(rec.hole[1]))
    trials: list[dict[str, Any]] = [{"success": bool(success[i]), "path_xy": paths[i], "target_xy": hole}
                                    for i in range(n)]
    final_err = [math.dist(xy[i], rec.hole) * 1e3 for i in range(n) if not success[i]]
    return {
        **episode_counts(success, out, steps, trials),
        "ats": ats(trials), "max_steps": max_steps, "play_m": play,
        "median_final_error_mm": float(np.median(final_err)) if final_err else None,
    }
