"""The physics-sim alignment environment: the fine-tuning world (the paper's real-world stage).

One simulated cell is grasped once and snapshotted (:class:`~taskctl.evaluation.align.AlignTrials`).
``reset`` restores the snapshot, puts the gear over a start offset from the TRUE peg axis
(uniform over the grid region within ``reach_mm``, :func:`~taskctl.evaluation.align.draw_start`,
seeded by the env's ``np_random``), descends with the real ``ApproachUntilForce`` until
contact and returns the wrist image, preprocessed to the policy's input size
(:func:`~taskctl.policy.observation.preprocess`, as the live behaviour does).

``step(action)`` executes the action with the REAL :class:`behaviors.align.Align` behaviour,
so the servo, the light downward push, the edge compliance, the local spiral once the
policy stops moving, the drop detection and the sideways-probe verification are exactly the
deployed ones. Align is built with ``agent_obs_shape``: whenever it has settled and taken a
picture it waits (:attr:`~behaviors.align.Align.awaiting` holds the image, which the env
returns as the observation, and that tick commands nothing, so the env steps no physics);
``step`` answers with :meth:`~behaviors.align.Align.act` and ticks on. The answering tick
repeats the waiting one on fresh readings and a fresh picture (one extra render per step).

Actions are the offline env's (:mod:`taskctl.training.offline_env`): discrete 8 for DQN
(:data:`DISCRETE_OFFSETS`, +-1/+-5 mm on x or y), or ``Box([-1, 1]^2)`` scaled to
+-``max_step`` (5 mm) for PPO. Sparse reward: 1.0 when Align reports the drop and the
simulator agrees the bore is on the peg (``truth.on_peg()``), else 0. Terminated when Align
ends (the drop onto the peg; or the gear slid off the peg's edge, or any other failure:
reward 0); truncated after ``max_steps`` actions, or when one action's execution runs past
``step_time_limit`` simulated seconds.

With ``feel`` (a :class:`~taskctl.motion.touch.TouchParams`) the agent is a feeling policy's:
Align steps by touches, the observation is ``{"image", "wrench"}`` (the wrench at rest under
the push, :func:`~taskctl.policy.observation.wrench_features`) and the discrete actions are
``action_table``'s (the fine table for the feeling DQN).

``info``: ``start_mm``, ``steps``, ``sim_time_s`` (since contact), ``lateral_error_mm``
(true gear-to-peg axis distance), ``outcome`` (``running``, ``on_peg``, ``off_peg``,
``failed``, ``stuck``, ``max_steps``), ``note`` (Align's feedback) and ``is_success``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np
from py_trees.common import Status

from behaviors.align import Align, AlignParams
from hw.interface import ReturnType
from taskctl.core.config import build
from taskctl.core.errors import HardwareError, MotionError
from taskctl.motion.touch import TouchParams
from taskctl.policy.actions import DEFAULT_MAX_STEP, action_to_offset, discrete_offsets
from taskctl.policy.observation import (
    HISTORY_DIM,
    WRENCH_DIM,
    preprocess,
    with_history,
    wrench_features,
)
from taskctl.run.loop import setup_tree
from taskctl.training.offline_env import DEFAULT_MAX_STEPS
from taskctl.trials.stage2 import AlignTrials, cell_seed, draw_start

if TYPE_CHECKING:
    from taskctl.trials.stage2 import AlignTrials

ActionMode = Literal["discrete", "continuous"]
DEFAULT_REACH_MM = 15.0
DEFAULT_STEP_TIME_LIMIT = 10.0  # s of simulated time for one action (a local spiral takes ~4 s)


class SimAlignEnv(gym.Env[np.ndarray, Any]):
    """Gymnasium env over the pybullet cell driving the real Align behaviour (see module doc).

    ``trials`` shares an existing grasped cell (the env then does not close it);
    ``align_overrides`` are :class:`behaviors.align.AlignParams` keys (Align's own step limit
    is set above ``max_steps``); ``backend`` the registry backend mapping (default pybullet).
    ``reset(options={"start_mm": (x, y)})`` starts at a given offset from the peg axis (mm).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        *,
        action_mode: ActionMode = "discrete",
        max_steps: int = DEFAULT_MAX_STEPS,
        max_step: float = DEFAULT_MAX_STEP,
        obs_size: tuple[int, int] = (64, 64),
        reach_mm: float = DEFAULT_REACH_MM,
        step_time_limit: float = DEFAULT_STEP_TIME_LIMIT,
        align_overrides: dict[str, Any] | None = None,
        backend: dict[str, Any] | None = None,
        trials: AlignTrials | None = None,
        render_mode: str | None = None,
        feel: TouchParams | None = None,
        action_table: str = "paper",
        curve: str = "linear",
        history: bool = False,
        source: str = "SimAlignEnv",
    ) -> None:
        if action_mode not in ("discrete", "continuous"):
            raise ValueError(f"action_mode must be 'discrete' or 'continuous', got {action_mode!r}")
        if max_steps < 1 or max_step <= 0 or reach_mm < 0.5 or step_time_limit <= 0:
            raise ValueError("max_steps >= 1, max_step > 0, reach_mm >= 0.5 and step_time_limit > 0 required")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")

        self.action_mode: ActionMode = action_mode
        self.curve = curve
        self.max_steps = int(max_steps)
        self.max_step = float(max_step)
        self.obs_size = (int(obs_size[0]), int(obs_size[1]))
        self.reach_mm = float(reach_mm)
        self.step_time_limit = float(step_time_limit)
        self.render_mode = render_mode
        h, w = self.obs_size
        self.feel, self.action_table = feel, action_table
        image = gym.spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8)
        self.observation_space: gym.spaces.Space[Any] = image if feel is None else gym.spaces.Dict(
            {"image": image, "wrench": gym.spaces.Box(-np.inf, np.inf, shape=(WRENCH_DIM + (HISTORY_DIM if history else 0),),
                                                      dtype=np.float32)})
        if history and feel is None:
            raise ValueError("SimAlignEnv: a step history (history=True) is read beside the wrench: it needs feel")
        self.history = bool(history)
        self.action_space: gym.spaces.Space[Any]
        if action_mode == "discrete":
            self.action_space = gym.spaces.Discrete(len(discrete_offsets(action_table)))
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        algo = "dqn" if action_mode == "discrete" else "ppo"
        self._owns_trials = trials is None
        self.trials = trials if trials is not None else AlignTrials(algo, None, backend, source=source)
        self.system = self.trials.system
        params = build(AlignParams, {"method": algo, "max_steps": self.max_steps + 1, **(align_overrides or {})},
                       source="SimAlignEnv align_overrides")
        self.align = Align("Align", params, agent_obs_shape=(h, w, 3), agent_touch=feel,  # the agent decides
                           agent_history=self.history)
        setup_tree(self.align, self.system, {"robot": self.trials.robot})
        self._start_mm = (0.0, 0.0)
        self._steps = 0
        self.cell_seed: int | None = None  # the episode's re-calibrated cell (a realistic world's)
        self._t_contact = 0.0
        self._outcome = "running"
        self._done = True

    # -- helpers -----------------------------------------------------------------------
    def action_to_offset(self, action: Any) -> tuple[float, float]:
        return action_to_offset(action, self.action_mode, self.max_step, table=self.action_table, curve=self.curve)

    def _capture(self) -> Any:
        frame = self.system.camera.capture()
        if frame is None:
            raise HardwareError("SimAlignEnv: the camera dropped a frame")
        image = preprocess(frame.rgb, self.obs_size)
        if self.feel is None:
            return image
        w = self.system.ft.read()
        wrench = wrench_features(w.force, w.torque)
        if self.history:
            wrench = with_history(wrench, self.align.last_step)
        return {"image": image, "wrench": wrench}

    def _advance(self) -> tuple[str, Any]:
        """Tick Align until it waits for an offset ("obs", image), ends ("done") or overruns ("stuck")."""
        sys, align = self.system, self.align
        t_end = sys.now() + self.step_time_limit
        while True:
            align.tick_once()
            if align.awaiting is not None:  # that tick commanded nothing: no physics step
                return "obs", align.awaiting
            if align.status != Status.RUNNING:
                return "done", None
            if sys.now() >= t_end - 1e-9:
                return "stuck", None
            if sys.step() is ReturnType.ERROR:
                raise HardwareError(f"{type(sys).__name__}.step() returned ERROR")

    def _stop_align(self) -> None:
        if self.align.status == Status.RUNNING:
            self.align.stop(Status.INVALID)  # terminate(): hold the arm, drop a pending answer

    def _info(self) -> dict[str, Any]:
        truth = self.system.truth
        assert truth is not None
        return {
            "start_mm": [float(self._start_mm[0]), float(self._start_mm[1])],
            "steps": self._steps,
            "sim_time_s": round(self.system.now() - self._t_contact, 6),
            "lateral_error_mm": round(float(truth.lateral_error()) * 1e3, 6),
            "outcome": self._outcome,
            "note": str(self.align.feedback_message),
            "is_success": self._outcome == "on_peg",
        }

    # -- gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Restore the grasped cell, approach a start (``options["start_mm"]`` or drawn), first image.

        A drawn start whose approach fails, or where the gear drops before the first image
        (the bore went straight over the peg), is replaced by a fresh draw. In a realistic world
        ``options["cell_seed"]`` picks the episode's re-calibrated cell (else the env draws one).
        """

        super().reset(seed=seed)
        if self.trials.imperfect is not None:  # each episode a re-calibrated cell (realistic world)
            chosen = (options or {}).get("cell_seed")
            self.cell_seed = int(self.np_random.integers(2**31)) if chosen is None else int(chosen)
            self.trials.imperfect.redraw(self.cell_seed)
        self._stop_align()
        given = (options or {}).get("start_mm")
        why = ""
        for _ in range(10 if given is None else 1):
            start = (float(given[0]), float(given[1])) if given is not None else draw_start(self.np_random, self.reach_mm)
            failed = self.trials.approach(start)
            if failed is None:
                self._start_mm, self._steps, self._t_contact = start, 0, self.system.now()
                self._outcome, self._done = "running", False
                self.align.feedback_message = ""
                kind, obs = self._advance()
                if kind == "obs" and obs is not None:
                    return obs, self._info()
                self._stop_align()
                failed = f"Align ended before its first image ({self.align.feedback_message})"
            why = f"start ({start[0]:.2f}, {start[1]:.2f}) mm: {failed}"
        raise MotionError(f"SimAlignEnv.reset: {why}")

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("SimAlignEnv.step() after the episode ended: call reset()")
        self.align.act(self.action_to_offset(action))
        kind, obs = self._advance()
        self._steps += 1
        reward, terminated, truncated = 0.0, False, False
        if kind == "done":
            truth = self.system.truth
            assert truth is not None
            if self.align.status == Status.SUCCESS:
                self._outcome = "on_peg" if truth.on_peg() else "off_peg"
            else:
                slid = "slid off" in str(self.align.feedback_message)
                self._outcome = "off_peg" if slid else "failed"
            reward = 1.0 if self._outcome == "on_peg" else 0.0
            terminated = True
        elif kind == "stuck":
            self._outcome, truncated = "stuck", True
        elif self._steps >= self.max_steps:
            self._outcome, truncated = "max_steps", True
        if obs is None:
            obs = self._capture()
        self._done = terminated or truncated
        return obs, reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        frame = self.system.camera.capture()
        return None if frame is None else np.array(frame.rgb, copy=True)

    def redraw_cell(self) -> None:
        """This episode's cell again (its calibration residual from the episode's draw, the sensor
        noise streams restarted), after another env sharing the cell re-calibrated it."""
        if self.trials.imperfect is not None and self.cell_seed is not None:
            self.trials.imperfect.redraw(self.cell_seed)

    def close(self) -> None:
        if getattr(self, "trials", None) is not None:
            self._stop_align()
            if self._owns_trials:
                self.trials.close()
            self.trials = None  # type: ignore[assignment]


# -- evaluation ------------------------------------------------------------------------------
def evaluate_sim(
    env: SimAlignEnv,
    act: Callable[[np.ndarray], Any],
    starts_mm: Sequence[Sequence[float]] | np.ndarray,
    seed: int | None = None,
) -> dict[str, Any]:
    """Run ``act`` (obs -> raw env action, deterministic) from each start offset (mm); summarise.

    ``seed``: start ``i`` runs in the cell :func:`~taskctl.trials.stage2.cell_seed` gives
    ``(seed, i)`` (a realistic world's re-calibration, eval align's cell for that start), so two
    policies evaluated with the same seed meet the same cells; None: the env's own draws.

    Returns a JSON-able dict: ``success_rate``, ``n_starts``, ``n_success``, ``mean_steps``
    and ``mean_sim_time_s`` over successes (None if none), ``outcomes`` (counts) and
    ``trials`` (start, success, steps, sim time, outcome per start). A start whose approach
    fails (``reset`` raises MotionError) counts as a failed trial, outcome ``approach_failed``,
    as in ``taskctl eval align``.
    """
    trials: list[dict[str, Any]] = []
    for i, s in enumerate(starts_mm):
        options = {"start_mm": (float(s[0]), float(s[1])), "cell_seed": None if seed is None else cell_seed(seed, i)}
        try:
            obs, info = env.reset(options=options)
        except MotionError as exc:  # e.g. a force spike above the approach's limit: a failed trial
            trials.append({"start_mm": [round(float(s[0]), 4), round(float(s[1]), 4)], "success": False,
                           "steps": 0, "sim_time_s": None, "outcome": "approach_failed", "note": str(exc)})
            continue
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(act(obs))
            done = term or trunc
        trials.append({"start_mm": [round(float(s[0]), 4), round(float(s[1]), 4)], "success": info["is_success"],
                       "steps": info["steps"], "sim_time_s": info["sim_time_s"], "outcome": info["outcome"]})
    good = [t for t in trials if t["success"]]
    outcomes: dict[str, int] = {}
    for t in trials:
        outcomes[t["outcome"]] = outcomes.get(t["outcome"], 0) + 1
    n = len(trials)
    return {
        "success_rate": len(good) / n if n else 0.0,
        "n_starts": n,
        "n_success": len(good),
        "mean_steps": float(np.mean([t["steps"] for t in good])) if good else None,
        "mean_sim_time_s": round(float(np.mean([t["sim_time_s"] for t in good])), 4) if good else None,
        "outcomes": outcomes,
        "trials": trials,
    }


def policy_actor(policy: Any) -> Callable[[np.ndarray], Any]:
    """obs -> raw env action for an :class:`~taskctl.policy.weights.AlignPolicy` or an SB3 model."""
    if hasattr(policy, "predict_action"):
        return lambda obs: policy.predict_action(obs, deterministic=True)

    def act(obs: np.ndarray) -> Any:
        a, _ = policy.predict(obs, deterministic=True)
        return a

    return act


__all__ = ["SimAlignEnv", "evaluate_sim", "policy_actor"]
