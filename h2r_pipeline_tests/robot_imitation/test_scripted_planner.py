"""The scripted IK executor solves every task in the policy's action space; its demonstrations."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import h2r_pipeline.robot_imitation  # noqa: F401  (registers the env)
from h2r_pipeline.robot_imitation import ENV_ID
from h2r_pipeline.robot_imitation.planner import collect_demonstrations, run_planner_episode


@pytest.mark.parametrize("task", ["reach", "pick", "move", "put"])
def test_planner_succeeds_at_2cm_on_seeded_cluttered_scenes(task):
    env = gym.make(ENV_ID, task=task, n_objects=19, tau_d=0.02)
    results = [run_planner_episode(env, seed) for seed in range(5)]
    env.close()
    wins = sum(r["is_success"] for r in results)
    assert wins >= 4, results
    for r in results:
        if r["is_success"]:
            assert r["termination_reason"] == "success" and r["final_distance"] <= 0.02


def test_planner_executes_a_parsed_command():
    env = gym.make(ENV_ID, command="put red block into yellow bowl")
    result = run_planner_episode(env, seed=3)
    env.close()
    assert result["task"] == "put" and result["target"] == "red block"
    assert result["place"] == "yellow bowl" and result["is_success"]


def test_planner_actions_stay_in_the_action_space_and_demonstrations_chain():
    env = gym.make(ENV_ID, task="pick", n_objects=8)
    demos = collect_demonstrations(env, n_episodes=2, seed=10)
    env.close()
    assert len(demos) == 2
    for d in demos:
        t = len(d["reward"])
        assert d["obs"].shape == (t, 37) and d["next_obs"].shape == (t, 37)
        assert d["action"].shape == (t, 7) and d["done"].shape == (t,)
        assert np.all(np.abs(d["action"]) <= 1.0)
        assert np.array_equal(d["obs"][1:], d["next_obs"][:-1])
        assert np.array_equal(d["obs"][1:, 30:], d["action"][:-1])  # a_{t-1} in the state
        if bool(d["is_success"]):
            assert d["done"][-1] and not d["done"][:-1].any()


def test_planner_labels_follow_the_state_when_another_driver_grabbed_or_dropped_the_target():
    # DAgger asks the planner for labels in states it did not drive to itself
    from h2r_pipeline.robot_imitation.planner import SUCTION_ON, ScriptedPlanner

    env = gym.make(ENV_ID, task="move", n_objects=8, tau_d=0.002)
    env.reset(seed=4)
    driver = ScriptedPlanner(env)
    for _ in range(100):
        env.step(driver.act())
        if env.unwrapped.robot.suction.held_body == env.unwrapped.target:
            break
    assert env.unwrapped.robot.suction.held_body == env.unwrapped.target
    late = ScriptedPlanner(env)  # joins with the target already held: no return to approach
    action = late.act()
    assert late.phase in ("lift", "carry") and action[6] == SUCTION_ON
    assert late.hold_offset is not None
    for _ in range(3):  # the other driver lets go: the labels go back to grasping it
        env.step(np.concatenate([np.zeros(6), [-1.0]]).astype(np.float32))
    assert env.unwrapped.robot.suction.held_body is None
    late.act()
    assert late.phase in ("approach", "descend") and late.hold_offset is None
    env.close()


def test_planner_holds_the_goal_for_the_authors_ten_steps_on_held_out_seeds():
    from h2r_pipeline import splits
    from h2r_pipeline.robot_imitation import evaluation
    from h2r_pipeline.robot_imitation.planner import PlannerDriver

    driver = PlannerDriver(evaluation.evaluation_env_factory("pick", n_objects=8))
    table = evaluation.evaluate_policy_thresholds(
        driver, driver.make_env, n_episodes=4, seed=splits.RL_EVALUATION.start,
        thresholds_cm=(2,), action="pick")
    row = table.iloc[0]
    assert row["algorithm"] == "scripted_planner"
    assert row["success_rate"] == 1.0 and row["single_step_success_rate"] == 1.0
    # ended after the held steps, not at the first step within the threshold
    assert row["mean_episode_length"] >= 10


def test_demonstrations_go_on_through_the_hold_instead_of_stopping_at_first_success():
    from dataclasses import replace

    from h2r_pipeline.robot_imitation.env import EnvConfig
    from h2r_pipeline.robot_imitation.planner import DEMO_HOLD_STEPS, holding_env_kwargs

    kwargs = holding_env_kwargs({"n_objects": 8, "tau_d": 0.02})
    assert kwargs["config"].success_hold_steps == DEMO_HOLD_STEPS == 10
    stricter = holding_env_kwargs({"config": replace(EnvConfig(), success_hold_steps=25)})
    assert stricter["config"].success_hold_steps == 25  # never fewer than asked for
    lengths = {}
    for name, kw in (("first", {"n_objects": 8, "tau_d": 0.02}), ("held", kwargs)):
        env = gym.make(ENV_ID, task="pick", **kw)
        res = run_planner_episode(env, seed=3, record=True)
        env.close()
        assert res["is_success"], (name, res)
        lengths[name] = res["steps"]
    # the held demonstration is the single-step one plus the 9 further steps at the goal
    assert lengths["held"] == lengths["first"] + DEMO_HOLD_STEPS - 1
