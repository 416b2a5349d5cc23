"""Welford running normalisation of observations (Eqs. 4-5), as a Gymnasium wrapper.

The statistics are part of a trained policy: save them with ``state_dict()`` next to the
weights, restore them with ``load_state_dict()`` and set ``frozen`` for evaluation so that the
test episodes do not move the mean and variance.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

EPSILON = 1e-7


class RunningMeanVar:
    """Welford's online mean and variance: M2 += (x - mu_old) * (x - mu_new), var = M2 / n."""

    def __init__(self, size: int) -> None:
        self.n = 0
        self.mean = np.zeros(size, dtype=np.float64)
        self.m2 = np.zeros(size, dtype=np.float64)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        self.n += 1
        delta = x - self.mean
        self.mean = self.mean + delta / self.n
        self.m2 = self.m2 + delta * (x - self.mean)

    @property
    def var(self) -> np.ndarray:
        return self.m2 / self.n if self.n > 0 else np.ones_like(self.m2)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var)


class WelfordNormalize(gym.ObservationWrapper):
    """Standardise observations with running Welford statistics: (O - mu) / (sigma + eps).

    ``indices`` selects the entries to normalise (default: all; the authors' code normalises
    only the 12 joint entries). ``clip`` optionally bounds the normalised values. While
    ``frozen`` the statistics are used but not updated.
    """

    def __init__(self, env: gym.Env, indices: Sequence[int] | None = None,
                 epsilon: float = EPSILON, clip: float | None = None,
                 frozen: bool = False) -> None:
        super().__init__(env)
        size = int(np.prod(env.observation_space.shape))
        self.indices = np.arange(size) if indices is None else np.asarray(indices, dtype=int)
        if self.indices.size and (self.indices.min() < 0 or self.indices.max() >= size):
            raise ValueError(f"indices must lie in [0, {size}), got {list(self.indices)}")
        self.epsilon = float(epsilon)
        self.clip = clip
        self.frozen = frozen
        self.stats = RunningMeanVar(len(self.indices))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, env.observation_space.shape,
                                                dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float64).copy()
        part = obs[self.indices]
        if not self.frozen:
            self.stats.update(part)
        norm = (part - self.stats.mean) / (self.stats.std + self.epsilon)
        if self.clip is not None:
            norm = np.clip(norm, -self.clip, self.clip)
        obs[self.indices] = norm
        return obs.astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to reproduce the normalisation (plain lists and numbers)."""
        return {"n": self.stats.n, "mean": self.stats.mean.tolist(),
                "m2": self.stats.m2.tolist(), "indices": self.indices.tolist(),
                "epsilon": self.epsilon, "clip": self.clip}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore statistics saved by ``state_dict``; the indices must match."""
        if list(state["indices"]) != self.indices.tolist():
            raise ValueError(f"normalisation indices differ: saved {state['indices']}, "
                             f"wrapper {self.indices.tolist()}")
        self.stats.n = int(state["n"])
        self.stats.mean = np.asarray(state["mean"], dtype=np.float64)
        self.stats.m2 = np.asarray(state["m2"], dtype=np.float64)
        self.epsilon = float(state["epsilon"])
        self.clip = state["clip"]
