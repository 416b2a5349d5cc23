"""The hold observation option: what it counts, and a fine-tuning run that reads it while its
frozen base reads the paper's 37 entries, evaluated in the paper's env."""

import numpy as np
import pytest
import torch as th
from tiny_rl import SMALL_ENV

from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation import observations as O
from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.env import LEARNABLE_ENV_KWARGS, OBS_SIZE
from h2r_pipeline.robot_imitation.env_factory import make_env
from h2r_pipeline.robot_imitation.planner import ScriptedPlanner, holding_env_kwargs
from h2r_pipeline.robot_imitation.policy import Policy, load_policy
from h2r_pipeline.robot_imitation.rl_configs import TD3Config


def test_hold_progress_counts_consecutive_steps_within_2cm_with_the_subgoals_done():
    kwargs = holding_env_kwargs({**SMALL_ENV, "max_steps": 100})
    paper = make_env("reach", **kwargs)
    held = make_env("reach", observation="paper+hold", **kwargs)
    assert held.observation_space.shape == (OBS_SIZE + 1,)
    obs_p, _ = paper.reset(seed=7)
    obs_h, _ = held.reset(seed=7)
    planner = ScriptedPlanner(held)
    run, seen = 0, []
    assert obs_h[-1] == 0.0 and np.array_equal(obs_h[:OBS_SIZE], obs_p)
    for _ in range(100):
        a = planner.act()
        obs_p, *_ = paper.step(a)
        obs_h, _, term, trunc, info = held.step(a)
        assert np.array_equal(obs_h[:OBS_SIZE], obs_p)  # the paper's state, unchanged
        run = run + 1 if info["ready_distance"] <= O.HOLD_RADIUS_M else 0
        assert info["hold_count"] == run
        assert obs_h[-1] == pytest.approx(min(run, 10) / 10)
        seen.append(obs_h[-1])
        if term or trunc:
            break
    paper.close()
    held.close()
    assert max(seen) == 1.0 and min(seen) == 0.0  # the planner reached and held the goal


def test_the_goal_observation_appends_the_squashed_tip_to_goal_vector():
    kwargs = {**SMALL_ENV, "action_mode": "cartesian", "obs_noise": False}
    paper = make_env("reach", **kwargs)
    goal = make_env("reach", observation="paper+goal", **kwargs)
    assert goal.observation_space.shape == (OBS_SIZE + 3,)
    obs_p, _ = paper.reset(seed=4)
    obs_g, _ = goal.reset(seed=4)
    u = goal.unwrapped
    for _ in range(6):
        assert np.array_equal(obs_g[:OBS_SIZE], obs_p)  # the paper's state, unchanged
        to_goal = u.goal - u.robot.tip_pose()[0]
        np.testing.assert_allclose(obs_g[OBS_SIZE:], np.tanh(to_goal / O.GOAL_SCALE_M),
                                   atol=1e-5)
        a = np.append(np.clip(to_goal / 0.02, -1, 1), -1.0).astype(np.float32)
        obs_p, *_ = paper.step(a)
        obs_g, *_ = goal.step(a)
    paper.close()
    goal.close()
    assert np.all(np.abs(obs_g[OBS_SIZE:]) < 1.0)
    # 1 cm from the goal is about 0.2, 10 cm nearly saturated
    assert np.tanh(0.01 / O.GOAL_SCALE_M) == pytest.approx(0.197, abs=1e-3)


def test_an_unknown_observation_option_is_refused():
    with pytest.raises(ValueError, match="observation must be one of"):
        make_env("reach", observation="paper+velocity", **SMALL_ENV)


def _cloned_policy(tmp_path):
    th.manual_seed(0)
    actor = th.nn.Sequential(th.nn.Linear(OBS_SIZE, 16), th.nn.ReLU(), th.nn.Linear(16, 7),
                             th.nn.Tanh())
    meta = {"learner": "td3", "action": "reach", "rl_updates": 0, "seed": 0,
            "config": {"bc_updates": 100, "demo_episodes": 5, "learning_starts": 0},
            "trained_on": {"training_envs": [0, 1], "demonstrations": [10_000, 10_005]},
            "trained_with": "bc (100 updates) + td3 (0 updates)", "algorithm": "bc"}
    return Policy(actor, None, meta).save(tmp_path / "cloned")


def test_fine_tuning_with_the_hold_observation_keeps_the_37_entry_base(tmp_path):
    base_dir = _cloned_policy(tmp_path)
    base = load_policy(base_dir)
    env_kwargs = {**SMALL_ENV, **LEARNABLE_ENV_KWARGS, "observation": "paper+hold"}
    cfg = TD3Config.finetune(str(base_dir), net_arch=(16, 16), learning_starts=40, batch_size=16,
                             critic_warmup_updates=0, checkpoint_every=100, normalize=False)
    res = T.train_policy("reach", "td3", cfg, tmp_path / "run", seed=1, total_steps=100,
                         env_kwargs=env_kwargs)
    tuned = load_policy(res.policy_path)
    assert O.policy_observation(tuned.meta) == "paper+hold"
    assert O.actor_input_size(tuned.actor) == OBS_SIZE + 1
    assert tuned.meta["rl_updates"] > 0 and tuned.algorithm == "td3 (from bc)"
    x = np.random.default_rng(0).normal(size=(6, OBS_SIZE + 1)).astype(np.float32)
    delta = np.abs(tuned.act(x) - base.act(x[:, :OBS_SIZE]))
    assert 0 < delta.max() <= cfg.residual_scale + 1e-6  # the base reads the first 37

    # the paper's evaluation env: the policy gets the observation it was trained with
    make = E.evaluation_env_factory("reach", n_objects=SMALL_ENV["n_objects"], max_steps=15)
    episodes = E.rollout_episodes(tuned, make, n_episodes=1, seed=100_000)
    assert len(episodes) == 1 and episodes["steps"].iloc[0] >= 1
    # an env that gives more than the paper's state, but not what the policy reads: refused
    with pytest.raises(ValueError, match="reads 37 observation entries"):
        O.env_for_policy(make_env("reach", observation="paper+hold", **SMALL_ENV), base)
