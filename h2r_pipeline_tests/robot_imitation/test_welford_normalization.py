"""Welford running normalisation (Eqs. 4-5) as a Gymnasium wrapper with saved statistics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from h2r_pipeline.robot_imitation.normalization import EPSILON, RunningMeanVar, WelfordNormalize


class _Replay(gym.Env):
    """A tiny env that emits a fixed sequence of observations."""

    def __init__(self, data: np.ndarray) -> None:
        self.data = data
        self.i = 0
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, data.shape[1:], np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.i = 0
        return self.data[0], {}

    def step(self, action):
        self.i += 1
        return self.data[self.i], 0.0, False, False, {}


def _data(n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(0)
    return (rng.normal(size=(n, 4)) * [1.0, 5.0, 0.1, 2.0] + [0, 3, -1, 10]).astype(np.float32)


def test_running_statistics_equal_the_batch_mean_and_population_variance():
    data = _data().astype(np.float64)
    stats = RunningMeanVar(4)
    for x in data:
        stats.update(x)
    assert np.allclose(stats.mean, data.mean(0))
    assert np.allclose(stats.var, data.var(0))  # sigma^2 = M2 / n


def test_wrapper_standardises_each_observation_with_the_statistics_so_far():
    data = _data()
    env = WelfordNormalize(_Replay(data))
    env.reset()
    for t in range(1, 20):
        obs, *_ = env.step(np.zeros(1))
        seen = data[: t + 1].astype(np.float64)
        expected = (data[t] - seen.mean(0)) / (seen.std(0) + EPSILON)
        assert np.allclose(obs, expected, atol=1e-5)


def test_only_the_selected_indices_are_normalised():
    data = _data()
    env = WelfordNormalize(_Replay(data), indices=[1, 3])
    env.reset()
    obs, *_ = env.step(np.zeros(1))
    assert obs[0] == data[1, 0] and obs[2] == data[1, 2]
    assert obs[1] != data[1, 1]
    with pytest.raises(ValueError, match="indices"):
        WelfordNormalize(_Replay(data), indices=[7])


def test_frozen_statistics_do_not_move_and_saved_state_restores_them():
    data = _data()
    env = WelfordNormalize(_Replay(data))
    env.reset()
    for _ in range(10):
        env.step(np.zeros(1))
    state = env.state_dict()
    env.frozen = True
    before = env.stats.mean.copy()
    frozen_obs, *_ = env.step(np.zeros(1))
    assert np.array_equal(env.stats.mean, before) and env.stats.n == state["n"]
    other = WelfordNormalize(_Replay(data), frozen=True)
    other.load_state_dict(state)
    other.reset()
    other.env.i = 10
    obs, *_ = other.step(np.zeros(1))
    assert np.allclose(obs, frozen_obs)
    with pytest.raises(ValueError, match="indices differ"):
        WelfordNormalize(_Replay(data), indices=[0]).load_state_dict(state)
