"""The offline grid environment: the paper's pre-training world over a recorded grid.

State: a grid cell (r, c). Observation: the image recorded at that cell (uint8 H x W x 3,
a copy). Actions move the gear by an x/y offset in metres and the next state is the grid
point nearest to the new position (the paper's approximation for continuous actions):

- ``action_mode="discrete"`` (DQN): 8 actions, -1, +1, -5, +5 mm along x, then along y
  (:data:`DISCRETE_OFFSETS`);
- ``action_mode="continuous"`` (PPO): ``Box([-1, 1]^2)`` scaled to +-``max_step`` (5 mm).

Reward (the paper's eq. for the reward, with the target at ``target_rc``): every step
``r = -(|c - c_t| / n_X + |r - r_t| / n_Y) / 2``; reaching the target gives ``r = 1`` and
terminates; an action that leaves the grid gives the distance term at the (off-grid)
lattice point it aimed at minus ``beta`` (10) and terminates, the state staying at the last
valid cell. Episodes are truncated after ``max_steps`` (30).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from taskctl.policy.actions import DEFAULT_MAX_STEP, DISCRETE_OFFSETS, ActionMode, action_to_offset
from taskctl.training.grid import GridData

DEFAULT_MAX_STEPS = 30
DEFAULT_BETA = 10.0



def distance_term(grid: GridData, r: int, c: int) -> float:
    """The paper's normalised Manhattan term -(|c-c_t|/n_X + |r-r_t|/n_Y)/2 at lattice (r, c)."""
    tr, tc = grid.target_rc
    return -(abs(c - tc) / grid.n_cols + abs(r - tr) / grid.n_rows) / 2.0


def move(grid: GridData, cell: tuple[int, int], dx: float, dy: float) -> tuple[int, int]:
    """Lattice point nearest to ``cell`` moved by (dx, dy) metres (may be off the grid)."""
    r, c = cell
    return (
        r + int(np.floor(dy / grid.pitch + 0.5)),
        c + int(np.floor(dx / grid.pitch + 0.5)),
    )


def transition(
    grid: GridData, cell: tuple[int, int], dx: float, dy: float, beta: float = DEFAULT_BETA
) -> tuple[tuple[int, int], float, bool, bool]:
    """One step of the grid world: returns (next cell, reward, terminated, out_of_bounds).

    Shared by the environment and the exact offline evaluation so both tell one story.
    """
    nr, nc = move(grid, cell, dx, dy)
    if not grid.contains(nr, nc):
        return cell, distance_term(grid, nr, nc) - beta, True, True
    if (nr, nc) == grid.target_rc:
        return (nr, nc), 1.0, True, False
    return (nr, nc), distance_term(grid, nr, nc), False, False


class OfflineGridEnv(gym.Env[np.ndarray, Any]):
    """Gymnasium environment replaying a :class:`GridData` recording (see module doc).

    ``reset(seed=..., options={"start": (r, c)})`` starts at a given cell; without it the
    start is uniform over the non-target cells. ``noise_std`` (grey levels) and
    ``jitter_px`` (pixels) add seeded observation augmentation; both are off by default.
    ``info`` holds ``cell``, ``offset`` (x, y metres from the peg axis), ``path`` (cells
    visited, start included), ``out_of_bounds`` and ``is_success``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        grid: GridData,
        *,
        action_mode: ActionMode = "discrete",
        max_steps: int = DEFAULT_MAX_STEPS,
        beta: float = DEFAULT_BETA,
        max_step: float = DEFAULT_MAX_STEP,
        noise_std: float = 0.0,
        jitter_px: int = 0,
        render_mode: str | None = None,
    ) -> None:
        if action_mode not in ("discrete", "continuous"):
            raise ValueError(f"action_mode must be 'discrete' or 'continuous', got {action_mode!r}")
        if max_steps < 1 or max_step <= 0 or beta < 0 or noise_std < 0 or jitter_px < 0:
            raise ValueError("max_steps >= 1, max_step > 0, beta >= 0, noise_std >= 0, jitter_px >= 0 required")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.grid = grid
        self.action_mode: ActionMode = action_mode
        self.max_steps = int(max_steps)
        self.beta = float(beta)
        self.max_step = float(max_step)
        self.noise_std = float(noise_std)
        self.jitter_px = int(jitter_px)
        self.render_mode = render_mode
        h, w, _ = grid.image_shape
        self.observation_space = gym.spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8)
        self.action_space: gym.spaces.Space[Any]
        if action_mode == "discrete":
            self.action_space = gym.spaces.Discrete(len(DISCRETE_OFFSETS))
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._starts = grid.start_cells()
        self._cell: tuple[int, int] = self._starts[0]
        self._path: list[tuple[int, int]] = []
        self._steps = 0

    # -- helpers -----------------------------------------------------------------------
    def action_to_offset(self, action: Any) -> tuple[float, float]:
        return action_to_offset(action, self.action_mode, self.max_step)

    def _obs(self) -> np.ndarray:
        img = self.grid.images[self._cell]
        if self.jitter_px:
            j = self.jitter_px
            sy, sx = (int(v) for v in self.np_random.integers(-j, j + 1, size=2))
            padded = np.pad(img, ((j, j), (j, j), (0, 0)), mode="edge")
            h, w, _ = img.shape
            img = padded[j + sy : j + sy + h, j + sx : j + sx + w]
        if self.noise_std:
            noisy = img.astype(np.float32) + self.np_random.normal(0.0, self.noise_std, img.shape)
            return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return np.array(img, dtype=np.uint8, copy=True)

    def _info(self, out_of_bounds: bool = False) -> dict[str, Any]:
        return {
            "cell": self._cell,
            "offset": self.grid.offset_of(*self._cell),
            "path": list(self._path),
            "out_of_bounds": out_of_bounds,
            "is_success": self._cell == self.grid.target_rc,
        }

    # -- gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        start = (options or {}).get("start")
        if start is None:
            self._cell = self._starts[int(self.np_random.integers(len(self._starts)))]
        else:
            r, c = int(start[0]), int(start[1])
            if not self.grid.contains(r, c):
                raise ValueError(f"start cell {(r, c)} is outside the {self.grid.n_rows} x {self.grid.n_cols} grid")
            self._cell = (r, c)
        self._path = [self._cell]
        self._steps = 0
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        dx, dy = self.action_to_offset(action)
        cell, reward, terminated, out = transition(self.grid, self._cell, dx, dy, self.beta)
        self._cell = cell
        if not out:
            self._path.append(cell)
        self._steps += 1
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info(out)

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode == "rgb_array":
            return np.array(self.grid.images[self._cell], copy=True)
        return None
