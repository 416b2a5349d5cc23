"""The experts of behaviour cloning: the tip and carry controllers on a real Cartesian env."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from tiny_rl import SMALL_ENV, tiny_config

from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.demonstrations import planner_rollouts
from h2r_pipeline.robot_imitation.env import LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS
from h2r_pipeline.robot_imitation.env_factory import make_env
from h2r_pipeline.robot_imitation.experts import (
    carry_controller,
    expert_for_episode,
    tip_controller,
)

CARTESIAN = {**SMALL_ENV, **LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS, "observation": "paper+goal"}


def _tip_to_goal(env) -> float:
    u = env.unwrapped
    return float(np.linalg.norm(u.robot.tip_pose()[0] - u.goal))


def test_the_tip_controller_brings_the_tip_to_the_goal_from_the_observation_alone():
    env = make_env("reach", **CARTESIAN)
    act = tip_controller()
    try:
        obs, _ = env.reset(seed=3)
        start = _tip_to_goal(env)
        best = start
        for _ in range(SMALL_ENV["max_steps"]):
            a = act(obs)
            assert a.shape == (4,) and a[3] == -1.0 and np.all(np.abs(a) <= 1.0)
            obs, *_ = env.step(a)
            best = min(best, _tip_to_goal(env))
        assert start > 0.1 and best < 0.03  # from tens of cm to within a few cm
        # the action reads the paper's entries only: the appended goal vector is ignored
        np.testing.assert_array_equal(act(obs), act(np.concatenate([obs[:37], -obs[37:]])))
    finally:
        env.close()


def test_the_tip_controller_refuses_the_joint_action_mode():
    env = make_env("reach", **SMALL_ENV)
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="Cartesian"):
            expert_for_episode("tip_controller", env)
        with pytest.raises(ValueError, match="expert must be one of"):
            expert_for_episode("oracle", env)
    finally:
        env.close()


def test_dagger_labels_are_the_tip_controllers_action_in_each_visited_state(tmp_path):
    cfg = tiny_config("td3", expert="tip_controller")
    runner = T._Runner("reach", "td3", cfg, tmp_path, 0, 60, None, CARTESIAN, None, None)
    runner.setup(resume=False)
    batch = planner_rollouts(runner.model, None, "reach", 1, seed=5, env_kwargs=CARTESIAN,
                             expert="tip_controller")
    runner.venv.close()
    with th.no_grad():  # the actor drove
        own = runner.model.actor(th.as_tensor(batch["obs"], dtype=th.float32)).numpy()
    np.testing.assert_allclose(batch["action"], own, atol=1e-6)
    act = tip_controller()  # and every label is the controller's action on that observation
    np.testing.assert_allclose(batch["label"], np.stack([act(o) for o in batch["obs"]]))
    # DART: noise on the tip entries, the suction signal as the controller sent it
    noisy = planner_rollouts(None, None, "reach", 1, seed=5, env_kwargs=CARTESIAN, noise=0.2,
                             expert="tip_controller")
    assert np.all(noisy["action"][:, 3] == -1.0)
    assert not np.allclose(noisy["action"][:, :3], noisy["label"][:, :3])


def test_a_clone_of_the_tip_controller_records_its_expert(tmp_path):
    import json

    cfg = tiny_config("td3", expert="tip_controller", demo_episodes=2, bc_updates=20,
                      dagger_rounds=1, dagger_episodes=1, bc_refit_updates=10,
                      learning_starts=1_000)
    res = T.train_policy("reach", "td3", cfg, tmp_path, total_steps=40, env_kwargs=CARTESIAN)
    meta = json.loads((res.policy_path / "policy.json").read_text())
    assert meta["config"]["expert"] == "tip_controller"
    assert meta["rl_updates"] == 0 and meta["algorithm"] == "bc+dagger"
    # two demonstrations and one DAgger episode, each the env's 40 steps
    assert meta["demo_transitions"] == 3 * SMALL_ENV["max_steps"]


@pytest.mark.parametrize("task", ["pick", "put"])
def test_the_carry_controller_grabs_the_object_and_brings_it_to_the_goal(task):
    # a full episode (100 steps): the object is grabbed, carried and held near the goal
    env = make_env(task, **{**CARTESIAN, "max_steps": 100})
    act = carry_controller()
    try:
        obs, _ = env.reset(seed=50001)
        u = env.unwrapped
        start = float(np.linalg.norm(u._task_state()["p_o"] - u.goal))
        grabbed, best, success = False, start, False
        for _ in range(100):
            a = act(obs)
            assert a.shape == (4,) and np.all(np.abs(a) <= 1.0)
            obs, _, term, trunc, info = env.step(a)
            grabbed = grabbed or u.robot.suction.held_body == u.target
            best = min(best, info["distance"])
            success = success or info["is_success"]
            if term or trunc:
                break
        assert grabbed and start > 0.1 and best < 0.02 and success
        # it reads the paper's entries only
        np.testing.assert_array_equal(act(obs), act(np.concatenate([obs[:37], -obs[37:]])))
    finally:
        env.close()


def test_the_tip_controller_expert_is_the_carry_controller_for_the_carrying_tasks():
    env = make_env("pick", **CARTESIAN)
    try:
        obs, _ = env.reset(seed=2)
        expert = expert_for_episode("tip_controller", env)
        np.testing.assert_array_equal(expert(obs), carry_controller()(obs))
        # far from the object: suction off and the tip above the object's top
        assert expert(obs)[3] == -1.0
    finally:
        env.close()
