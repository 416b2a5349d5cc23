"""The env factory: the paper's env per primitive, the privileged observation and the merged
Welford statistics of several envs."""

from __future__ import annotations

import numpy as np
from tiny_rl import SMALL_ENV

from h2r_pipeline.robot_imitation.asym_ppo import PrivilegedObservation
from h2r_pipeline.robot_imitation.env_factory import (
    make_env,
    merge_normalizer_states,
    normalize_with,
)
from h2r_pipeline.robot_imitation.normalization import RunningMeanVar


def test_merged_normaliser_equals_welford_over_all_observations():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(30, 4)), rng.normal(2.0, 3.0, size=(50, 4))
    states = []
    for part in (a, b):
        r = RunningMeanVar(4)
        for x in part:
            r.update(x)
        states.append({"n": r.n, "mean": r.mean.tolist(), "m2": r.m2.tolist(),
                       "indices": [0, 1, 2, 3], "epsilon": 1e-7, "clip": None})
    merged = merge_normalizer_states(states)
    both = np.concatenate([a, b])
    assert merged["n"] == 80
    np.testing.assert_allclose(merged["mean"], both.mean(0))
    np.testing.assert_allclose(np.asarray(merged["m2"]) / 80, both.var(0))
    normed = normalize_with(merged, both)
    np.testing.assert_allclose(normed.mean(0), 0.0, atol=1e-5)


def test_privileged_half_is_the_noise_free_observation():
    env = PrivilegedObservation(make_env("reach", **SMALL_ENV))
    obs, _ = env.reset(seed=4)
    clean_env = make_env("reach", obs_noise=False, **SMALL_ENV)
    clean, _ = clean_env.reset(seed=4)
    noisy, privileged = obs[:37], obs[37:]
    np.testing.assert_allclose(privileged, clean, atol=1e-6)
    assert not np.allclose(noisy, privileged)
    np.testing.assert_allclose(noisy[:6], privileged[:6], atol=0.0051)
    env.close()
    clean_env.close()


def test_make_env_builds_the_default_scene_size():
    from h2r_pipeline.robot_imitation.scene import SceneConfig
    from h2r_pipeline.settings import N_OBJECTS

    assert SceneConfig().n_objects == N_OBJECTS == 19
    env = make_env("reach", seed=2)
    try:
        assert env.unwrapped.scene_config.n_objects == N_OBJECTS
    finally:
        env.close()
