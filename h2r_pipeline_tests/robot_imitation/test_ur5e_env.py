"""The registered UR5e suction env: API checks, state table, terminations, determinism, commands."""

from __future__ import annotations

import math
import multiprocessing
import warnings

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import h2r_pipeline.robot_imitation  # noqa: F401  (registers the env)
from h2r_pipeline.robot_imitation import ENV_ID
from h2r_pipeline.robot_imitation.env import OBS_LAYOUT, TERMINATION_REASONS, UR5eSuctionEnv
from h2r_pipeline.robot_imitation.robot import SUCTION_LENGTH, dh_forward_kinematics


def _make(**kw) -> gym.Env:
    return gym.make(ENV_ID, **kw)


@pytest.fixture
def quiet_env():
    env = _make(task="reach", n_objects=1, obs_noise=False)
    yield env
    env.close()


def _ik(env: UR5eSuctionEnv, position, yaw: float = 0.0) -> np.ndarray:
    orn = p.getQuaternionFromEuler((math.pi, 0.0, yaw))
    q = p.calculateInverseKinematics(env.robot.body, env.robot.tip_link, list(position), orn,
                                     maxNumIterations=200, residualThreshold=1e-6,
                                     physicsClientId=env.client)
    return np.asarray(q[:6])


@pytest.mark.parametrize("task", ["reach", "pick", "move", "put"])
def test_env_passes_gymnasium_check_env_at_19_objects_warning_only_of_unbounded_boxes(task):
    env = _make(task=task, n_objects=19)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()
    others = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert others == []


def _episode(task: str, seed: int, steps: int = 30, env: gym.Env | None = None) -> dict:
    """Observations, rewards and success flags of ``steps`` seeded random actions."""
    own = env is None
    env = env or _make(task=task, n_objects=19)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace, rewards, success = [obs], [], []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
        trace.append(obs)
        rewards.append(r)
        success.append(info["is_success"])
        if term or trunc:
            break
    if own:
        env.close()
    return {"obs": np.array(trace), "rewards": np.array(rewards), "success": success}


def _episode_in_child(args: tuple[str, int]) -> dict:
    return _episode(*args)


def test_an_episode_does_not_depend_on_the_episodes_run_before_it():
    env = _make(task="pick", n_objects=19)
    first = _episode("pick", 5, env=env)
    _episode("pick", 9, env=env)
    _episode("move", 3)  # another env in the same process
    again = _episode("pick", 5, env=env)
    env.close()
    fresh = _episode("pick", 5)
    for other in (again, fresh):
        assert np.array_equal(first["obs"], other["obs"])
        assert np.array_equal(first["rewards"], other["rewards"])
        assert first["success"] == other["success"]


def test_same_seed_and_actions_replay_the_same_episode_in_another_process():
    here = _episode("put", 21)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        there = pool.map(_episode_in_child, [("put", 21)])[0]
        pool.close()  # let the worker exit: the with block's terminate() hangs on a worker
        pool.join()  # that ignores SIGTERM (inherited, e.g. from a job runner)
    assert np.array_equal(here["obs"], there["obs"])
    assert np.array_equal(here["rewards"], there["rewards"])
    assert here["success"] == there["success"]


def test_observation_blocks_follow_the_documented_state_table(quiet_env):
    obs, info = quiet_env.reset(seed=3)
    env = quiet_env.unwrapped
    assert obs.shape == (37,) and obs.dtype == np.float32
    assert sum(size for _, _, size in OBS_LAYOUT) == 37
    blocks = {name: obs[start:start + size] for name, start, size in OBS_LAYOUT}
    q, _ = env.robot.joint_states()
    assert np.allclose(blocks["joint_positions"], q, atol=1e-6)
    assert blocks["suction_contact"].tolist() == [0.0, 0.0]
    pos, orn = p.getBasePositionAndOrientation(env.target, physicsClientId=env.client)
    scale = env.scene_config.table_size
    assert np.allclose(blocks["p_o"], (np.array(pos) - env.ws_centre) / scale, atol=1e-6)
    assert np.allclose(blocks["R_o"], orn, atol=1e-6)
    tip, _ = env.robot.tip_pose()
    assert np.allclose(blocks["p_eo"], (np.array(pos) - tip) / scale, atol=1e-6)
    assert np.allclose(blocks["p_og"], (info["goal"] - np.array(pos)) / scale, atol=1e-6)
    assert np.allclose(blocks["previous_action"], 0.0)
    action = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.5, -1.0], dtype=np.float32)
    obs, *_ = quiet_env.step(action)
    assert np.allclose(obs[30:37], action)


def test_observation_noise_is_uniform_within_the_table_1_bounds():
    noisy = _make(task="pick", n_objects=3, obs_noise=True)
    clean = _make(task="pick", n_objects=3, obs_noise=False)
    a, _ = noisy.reset(seed=5)
    b, _ = clean.reset(seed=5)
    diff = np.abs(a - b)
    assert np.all(diff[0:6] <= 0.005 + 1e-6) and np.any(diff[0:6] > 0)
    assert np.all(diff[6:12] <= 0.05 + 1e-6)
    assert np.all(diff[30:37] == 0)
    noisy.close()
    clean.close()


def test_same_seed_gives_the_same_trajectory():
    runs = []
    for _ in range(2):
        env = _make(task="put", n_objects=19)
        obs, info = env.reset(seed=11)
        rng = np.random.default_rng(0)
        trace = [obs]
        rewards = []
        for _ in range(25):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
            trace.append(obs)
            rewards.append(r)
            if term or trunc:
                break
        runs.append((np.array(trace), np.array(rewards), info["target"], info["place"]))
        env.close()
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2:] == runs[1][2:]


def test_different_seeds_give_different_layouts():
    env = _make(task="move", n_objects=19)
    _, a = env.reset(seed=1)
    _, b = env.reset(seed=2)
    assert (a["target"], a["place"], tuple(a["goal"])) != (b["target"], b["place"],
                                                          tuple(b["goal"]))
    env.close()


def test_info_carries_every_reward_term_and_the_episode_status(quiet_env):
    quiet_env.reset(seed=0)
    _, reward, _, _, info = quiet_env.step(np.zeros(7, dtype=np.float32))
    for key in ("r_approach", "r_interaction", "r_alignment", "c_collision", "c_step_limit",
                "c_ee_inclination", "c_action_smoothness", "c_object_inclination",
                "c_workspace", "is_success", "termination_reason", "distance",
                "final_distance", "contact", "suction"):
        assert key in info
    gain = info["r_approach"] + info["r_interaction"] + info["r_alignment"]
    loss = sum(info[k] for k in ("c_collision", "c_step_limit", "c_ee_inclination",
                                 "c_action_smoothness", "c_object_inclination", "c_workspace"))
    assert reward == pytest.approx((gain - loss) / 10.0)
    assert info["r_interaction"] == 0.0 and not info["contact"]  # gated by contact


def test_suction_switches_on_but_grabs_nothing_far_from_objects(quiet_env):
    quiet_env.reset(seed=0)
    _, _, _, _, info = quiet_env.step(np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32))
    assert info["suction"] and not info["held"] and not info["contact"]
    assert quiet_env.unwrapped.robot.suction.held_body is None
    _, _, _, _, info = quiet_env.step(np.array([0, 0, 0, 0, 0, 0, 0.03], dtype=np.float32))
    assert not info["suction"]  # below the 0.04 threshold


def test_timeout_truncates_with_the_step_limit_penalty():
    env = _make(task="pick", n_objects=2, max_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        _, _, term, trunc, info = env.step(np.zeros(7, dtype=np.float32))
    assert trunc and not term
    assert info["termination_reason"] == "timeout" and info["c_step_limit"] == 2.0
    env.close()


def _free_table_point(env: UR5eSuctionEnv) -> np.ndarray:
    pos, _ = p.getBasePositionAndOrientation(env.target, physicsClientId=env.client)
    candidates = [np.array([x, y]) for x in (-0.15, 0.15) for y in (-0.4, -0.6)]
    return max(candidates, key=lambda c: np.linalg.norm(c - np.array(pos[:2])))


def test_touching_the_table_ends_the_episode_as_a_ground_collision(quiet_env):
    quiet_env.reset(seed=0)
    env = quiet_env.unwrapped
    xy = _free_table_point(env)
    q = _ik(env, [xy[0], xy[1], -0.004])
    quiet_env.reset(seed=0, options={"joint_positions": q})
    _, reward, term, _, info = quiet_env.step(np.zeros(7, dtype=np.float32))
    assert term and info["termination_reason"] == "collision_ground"
    assert info["c_collision"] == 3.0 and reward < 0


def test_folding_the_arm_onto_itself_ends_the_episode_as_a_self_collision(quiet_env):
    q = np.array(quiet_env.unwrapped.home)
    q[2], q[3] = 3.0, 0.0  # elbow folded back: the wrist meets the upper arm
    quiet_env.reset(seed=0, options={"joint_positions": q})
    _, _, term, _, info = quiet_env.step(np.zeros(7, dtype=np.float32))
    assert term and info["termination_reason"] == "collision_self"


def test_driving_a_joint_into_its_limit_ends_the_episode(quiet_env):
    q = np.array(quiet_env.unwrapped.home)
    q[5] = 2 * math.pi - 0.01  # wrist 3 spins about the tool axis: nothing else changes
    quiet_env.reset(seed=0, options={"joint_positions": q})
    _, _, term, _, info = quiet_env.step(np.array([0, 0, 0, 0, 0, 1, 0], dtype=np.float32))
    assert term and info["termination_reason"] == "joint_limit"


def test_leaving_the_table_area_ends_the_episode_with_the_workspace_penalty(quiet_env):
    q = np.array(quiet_env.unwrapped.home)
    q[0] += 1.3  # base turned: the tool points away from the table
    quiet_env.reset(seed=0, options={"joint_positions": q})
    _, _, term, _, info = quiet_env.step(np.zeros(7, dtype=np.float32))
    assert term and info["termination_reason"] == "workspace" and info["c_workspace"] > 0


def test_pressing_the_cup_on_the_target_with_suction_grabs_it_and_counts_as_contact():
    env = _make(task="pick", n_objects=1, obs_noise=False)
    env.reset(seed=4)
    u = env.unwrapped
    grasp = u._task_state()["p_grasp"]
    q = _ik(u, grasp + np.array([0.0, 0.0, -0.003]))
    env.reset(seed=4, options={"joint_positions": q})
    obs, _, _, _, info = env.step(np.array([0, 0, 0, 0, 0, 0, 1.0], dtype=np.float32))
    assert info["held"] and info["contact"] and info["suction"]
    assert obs[12] == 1.0 and obs[13] == 1.0
    assert info["r_interaction"] > 0
    env.close()


def test_random_actions_never_produce_nan_or_unknown_termination():
    env = _make(task="put", n_objects=19)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(2000):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        if term or trunc:
            assert info["termination_reason"] in TERMINATION_REASONS
            env.reset()
    env.close()


def test_command_sets_task_target_and_place():
    env = _make(command="put red block into yellow bowl")
    _, info = env.reset(seed=0)
    u = env.unwrapped
    assert u.task == "put" and info["target"] == "red block" and info["place"] == "yellow bowl"
    phrases = [o.phrase for o in u.layout.objects]
    assert phrases.count("red block") == 1 and phrases.count("yellow bowl") == 1
    assert len(phrases) >= 15
    env.close()
    env = _make(command="pick green apple up", n_objects=4)
    _, info = env.reset(seed=0)
    assert env.unwrapped.task == "pick" and info["target"] == "green apple"
    env.close()


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="task must be one of"):
        UR5eSuctionEnv(task="fly")
    with pytest.raises(ValueError, match="not a robot primitive"):
        UR5eSuctionEnv(command="push red block left")
    with pytest.raises(ValueError, match="unknown action word 'juggle'"):
        UR5eSuctionEnv(command="juggle the red block")
    with pytest.raises(ValueError, match="takes no goal"):
        UR5eSuctionEnv(task="reach", goal="yellow bowl")
    with pytest.raises(ValueError, match="colour"):
        UR5eSuctionEnv(task="pick", target_object="shiny block")


def test_explicit_goal_position_is_the_target_of_move():
    goal = (0.05, -0.5, 0.2)
    env = _make(task="move", target_object="blue ball", goal=goal, n_objects=6)
    _, info = env.reset(seed=0)
    assert info["target"] == "blue ball" and info["place"] is None
    assert np.allclose(info["goal"], goal)
    env.close()


def test_rgb_array_render_is_a_640_by_480_image():
    env = _make(task="reach", n_objects=3, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.close()


def test_tip_of_the_env_robot_is_the_dh_tip(quiet_env):
    quiet_env.reset(seed=0)
    u = quiet_env.unwrapped
    q, _ = u.robot.joint_states()
    tip, _ = u.robot.tip_pose()
    assert np.allclose(tip, dh_forward_kinematics(q, SUCTION_LENGTH)[:3, 3], atol=1e-6)


def test_learnable_variant_keeps_the_episode_going_after_success_and_pays_for_it():
    """``LEARNABLE_ENV_KWARGS``: success does not end the episode, and a step that meets it
    pays the goal reward's bonus; the paper's env ends the episode there."""
    from h2r_pipeline.robot_imitation.env import LEARNABLE_ENV_KWARGS
    from h2r_pipeline.robot_imitation.planner import ScriptedPlanner

    outcomes = {}
    for name, kwargs in (("paper", {}), ("learnable", LEARNABLE_ENV_KWARGS)):
        env = gym.make(ENV_ID, task="reach", obs_noise=False, **kwargs)
        env.reset(seed=5)
        planner = ScriptedPlanner(env.unwrapped)
        first, after = None, []
        for t in range(100):
            _, r, term, trunc, info = env.step(planner.act())
            if info["is_success"] and first is None:
                first = (t, term, r)
            elif first is not None:
                after.append(r)
            if term or trunc:
                break
        env.close()
        outcomes[name] = (first, after, info["termination_reason"])
    (_, term_p, _), after_p, _ = outcomes["paper"]
    (_, term_l, r_l), after_l, _ = outcomes["learnable"]
    assert term_p and not after_p
    assert not term_l and r_l > 1.0 and len(after_l) > 0
