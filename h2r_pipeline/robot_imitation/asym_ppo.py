"""Asymmetric PPO (Asym-PPO, a baseline of Sec. 4): the critic sees the privileged state.

The actor acts on the noisy observation of Table 1, as at deployment; the value function
additionally gets the noise-free state, which only the simulator knows. SB3's PPO expresses
this with two feature extractors that slice one concatenated observation:

    [ noisy observation (37) | privileged, noise-free observation (37) ]

``PrivilegedObservation`` builds that concatenation from the env; ``AsymmetricActorCriticPolicy``
feeds the first half to the actor and the second half to the critic. Everything else is SB3's
PPO unchanged.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


def privileged_observation(env: gym.Env) -> np.ndarray:
    """The env's current observation without observation noise (its RNG is not advanced)."""
    base = env.unwrapped
    public = getattr(base, "privileged_observation", None)
    if callable(public):
        return np.asarray(public(), dtype=np.float32)
    # the env has no public hook: compute the observation with noise switched off
    saved = base.config
    base.config = replace(saved, obs_noise=False)
    try:
        goal = base.goal.copy()
        obs = base._observation(base._task_state())
        base.goal = goal
    finally:
        base.config = saved
    return np.asarray(obs, dtype=np.float32)


class PrivilegedObservation(gym.ObservationWrapper):
    """Append the noise-free observation to the noisy one: shape (2 * n,)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        n = int(np.prod(env.observation_space.shape))
        self.public_size = n
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2 * n,), dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        clean = privileged_observation(self.env)
        return np.concatenate([np.asarray(observation, dtype=np.float32), clean])


class SliceExtractor(BaseFeaturesExtractor):
    """Features = observation[:, start:stop] (no parameters)."""

    def __init__(self, observation_space: gym.spaces.Box, start: int, stop: int) -> None:
        if not 0 <= start < stop <= observation_space.shape[0]:
            raise ValueError(f"slice [{start}, {stop}) outside an observation of size "
                             f"{observation_space.shape[0]}")
        super().__init__(observation_space, features_dim=stop - start)
        self.start, self.stop = start, stop

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return observations[:, self.start:self.stop]


class AsymmetricActorCriticPolicy(ActorCriticPolicy):
    """PPO policy whose actor reads the first half of the observation, the critic the second."""

    def __init__(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Space,
                 lr_schedule: Any, **kwargs: Any) -> None:
        size = observation_space.shape[0]
        if size % 2:
            raise ValueError(f"asymmetric observation must have an even size, got {size}")
        half = size // 2
        kwargs.update(features_extractor_class=SliceExtractor,
                      features_extractor_kwargs={"start": 0, "stop": half},
                      share_features_extractor=False)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
        # the critic's extractor has no parameters, so the optimizer built above stays valid
        self.vf_features_extractor = SliceExtractor(observation_space, half, size)
