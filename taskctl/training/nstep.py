"""n-step returns for DQN on dict observations (image + wrench).

SB3 2.9 sets up n-step targets for array observations only (``NStepReplayBuffer``) and
refuses them for ``Dict`` spaces. :class:`NStepDictReplayBuffer` stores transitions as the
plain ``DictReplayBuffer`` does and computes the n-step target when it samples: for a
transition at ``t`` it sums ``gamma**k * r[t + k]`` up to ``n`` rewards, stopping at the first
transition that ends an episode (termination or time limit) or at the newest one stored (what
follows it in the ring is older data), and hands back the observation after the last reward
used with the bootstrap discount ``gamma**(rewards used)``; DQN's target is then
``R + (1 - done) * discount * max Q'``. A time limit does not count as done: the target
bootstraps from where the episode was cut off, as the one-step buffer does.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples


class NStepDictReplayBuffer(DictReplayBuffer):
    """A ``DictReplayBuffer`` whose samples carry n-step returns (see the module doc)."""

    def __init__(self, *args: Any, n_steps: int = 3, gamma: float = 0.99, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if n_steps < 1 or not 0.0 < gamma <= 1.0:
            raise ValueError(f"n_steps >= 1 and gamma in (0, 1] required, got {n_steps}, {gamma}")
        if self.optimize_memory_usage:
            raise ValueError("NStepDictReplayBuffer keeps next observations apart: optimize_memory_usage is not supported")
        self.n_steps, self.gamma = int(n_steps), float(gamma)

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> DictReplayBufferSamples:  # type: ignore[override]
        n = self.n_steps
        env_idx = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        ahead = np.arange(n)[None, :]
        idx = (batch_inds[:, None] + ahead) % self.buffer_size  # (B, n): the transitions after each sample
        col = env_idx[:, None]
        ends = np.logical_or(self.dones[idx, col] > 0, self.timeouts[idx, col] > 0)
        ends |= idx == (self.pos - 1) % self.buffer_size  # the newest transition: nothing after it belongs
        last = np.where(ends.any(axis=1), ends.argmax(axis=1), n - 1)  # offset of the last reward used
        used = ahead <= last[:, None]
        rewards = self._normalize_reward(self.rewards[idx, col], env)
        returns = (rewards * self.gamma ** ahead * used).sum(axis=1, dtype=np.float32).reshape(-1, 1)
        end = (batch_inds + last) % self.buffer_size
        done = (self.dones[end, env_idx] * (1 - self.timeouts[end, env_idx])).reshape(-1, 1)
        discounts = (self.gamma ** (last + 1)).astype(np.float32).reshape(-1, 1)
        obs = self._normalize_obs({k: o[batch_inds, env_idx, :] for k, o in self.observations.items()}, env)
        nxt = self._normalize_obs({k: o[end, env_idx, :] for k, o in self.next_observations.items()}, env)
        assert isinstance(obs, dict) and isinstance(nxt, dict)
        return DictReplayBufferSamples(
            observations={k: self.to_torch(v) for k, v in obs.items()},
            actions=self.to_torch(self.actions[batch_inds, env_idx]),
            next_observations={k: self.to_torch(v) for k, v in nxt.items()},
            dones=self.to_torch(done),
            rewards=self.to_torch(returns),
            discounts=self.to_torch(discounts),
        )
