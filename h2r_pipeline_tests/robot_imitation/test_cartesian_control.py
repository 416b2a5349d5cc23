"""Cartesian tip actions (``action_mode="cartesian"``): real PyBullet, real UR5e."""

import numpy as np
import pytest

from h2r_pipeline.robot_imitation import cartesian_control as cc
from h2r_pipeline.robot_imitation.env import (
    ENV_VARIANTS,
    LEARNABLE_CARTESIAN_ENV_KWARGS,
    interface_kwargs,
)
from h2r_pipeline.robot_imitation.env_factory import make_env
from h2r_pipeline.robot_imitation.evaluation import evaluation_env_factory
from h2r_pipeline.robot_imitation.robot import HOME_JOINTS, SUCTION_LENGTH, dh_forward_kinematics


@pytest.fixture()
def cart_env():
    env = make_env("reach", n_objects=5, action_mode="cartesian", obs_noise=False)
    yield env
    env.close()


def test_inverse_kinematics_reaches_the_point_with_the_cup_pointing_down():
    home = dh_forward_kinematics(HOME_JOINTS, SUCTION_LENGTH)
    goal = home[:3, 3] + np.array([0.03, -0.02, -0.04])
    q = cc.inverse_kinematics(np.array(HOME_JOINTS), goal)
    pose = dh_forward_kinematics(q, SUCTION_LENGTH)
    assert np.linalg.norm(pose[:3, 3] - goal) < 2e-4
    assert pose[2, 2] == pytest.approx(-1.0, abs=1e-3)  # tool z-axis straight down


def test_the_cartesian_mode_takes_tip_steps_and_suction(cart_env):
    env = cart_env.unwrapped
    assert cart_env.action_space.shape == (4,)
    cart_env.reset(seed=3)
    start = cc.commanded_tip(env.joint_targets)
    for _ in range(3):
        obs, *_ = cart_env.step(np.array([0.0, 0.0, 1.0, -1.0], dtype=np.float32))
    moved = cc.commanded_tip(env.joint_targets) - start
    # three steps of at most cartesian_step upward, none sideways
    assert 0.01 < moved[2] <= 3 * env.config.cartesian_step + 1e-6
    assert np.linalg.norm(moved[:2]) < 2e-3
    # the observation keeps Table 1's layout: a_{t-1} as 7 values (tip step, zeros, suction)
    assert obs.shape == (37,)
    np.testing.assert_allclose(obs[30:37], [0, 0, 1, 0, 0, 0, -1])
    tip_rot = dh_forward_kinematics(env.joint_targets, SUCTION_LENGTH)[:3, :3]
    assert tip_rot[2, 2] == pytest.approx(-1.0, abs=1e-2)


def test_a_joint_never_moves_faster_than_the_papers_cap(cart_env):
    env = cart_env.unwrapped
    cart_env.reset(seed=4)
    for a in ([1, 1, -1, -1], [-1, 1, 1, -1], [1, -1, 0, -1]):
        before = env.joint_targets.copy()
        cart_env.step(np.array(a, dtype=np.float32))
        assert np.max(np.abs(env.joint_targets - before)) <= env.config.action_scale + 1e-9


def test_a_straight_line_to_the_grasp_point_solves_reach(cart_env):
    """The mode's point: moving the cup toward the target's top is enough to succeed."""
    env = cart_env.unwrapped
    solved = 0
    for seed in range(4):
        cart_env.reset(seed=seed)
        for _ in range(100):
            tip = cc.commanded_tip(env.joint_targets)
            gap = env.goal - tip
            if np.linalg.norm(gap) < 0.004:
                gap = np.zeros(3)  # there: hold still
            a = np.append(np.clip(gap / env.config.cartesian_step, -1, 1), -1.0)
            *_, term, trunc, info = cart_env.step(a.astype(np.float32))
            if term or trunc:
                break
        solved += info["termination_reason"] == "success"
    assert solved >= 2


def test_a_bad_action_mode_or_size_is_refused():
    with pytest.raises(ValueError, match="action_mode must be one of joint, cartesian"):
        make_env("reach", n_objects=3, action_mode="torque")
    env = make_env("reach", n_objects=3, action_mode="cartesian")
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.zeros(7))
    env.close()


def test_evaluation_rebuilds_the_policys_action_mode_but_not_its_training_reward():
    kw = interface_kwargs(LEARNABLE_CARTESIAN_ENV_KWARGS)
    assert kw == {"action_mode": "cartesian"}
    assert interface_kwargs(ENV_VARIANTS["learnable"]) == {}
    env = evaluation_env_factory("reach", n_objects=3, **kw)()
    u = env.unwrapped
    assert env.action_space.shape == (4,)
    assert u.config.terminate_on_success and u.config.success_hold_steps == 10
    assert u.reward_config.form != "goal"
    env.close()


def test_the_commanded_tip_stays_above_the_table_and_inside_the_reachable_ring(cart_env):
    """Pushing down at the table's corner ended episodes (cup on the table, sagging arm)."""
    env = cart_env.unwrapped
    cart_env.reset(seed=1)
    for _ in range(60):
        *_, term, trunc, info = cart_env.step(np.array([1.0, -1.0, -1.0, -1.0], np.float32))
        assert info["termination_reason"] not in ("collision_ground", "workspace")
    tip = cc.commanded_tip(env.joint_targets)
    assert tip[2] == pytest.approx(env.scene_config.table_height + cc.TABLE_CLEARANCE, abs=1e-3)
    assert np.hypot(tip[0], tip[1]) <= cc.MAX_RADIUS + 1e-3


def _measured_env(reference: str = "measured"):
    return make_env("reach", n_objects=5, action_mode="cartesian",
                    cartesian_reference=reference, obs_noise=False)


@pytest.mark.parametrize("reference", cc.CARTESIAN_REFERENCES)
def test_a_measured_step_depends_only_on_the_observed_joints(reference):
    """The same joints, reached by a run of steps or given at reset, give the same next joint
    targets from the measured tip (the state is Markov); from the commanded tip they differ by
    how far the targets ran ahead of the arm."""
    moved, fresh = _measured_env(reference), _measured_env(reference)
    moved.reset(seed=2)
    for _ in range(6):
        moved.step(np.array([1.0, 0.0, 0.0, -1.0], np.float32))
    q = moved.unwrapped.robot.joint_states()[0].copy()
    fresh.reset(seed=2, options={"joint_positions": q})
    flip = np.array([-1.0, 0.0, 0.0, -1.0], np.float32)
    moved.step(flip)
    fresh.step(flip)
    gap = np.linalg.norm(cc.commanded_tip(moved.unwrapped.joint_targets)
                         - cc.commanded_tip(fresh.unwrapped.joint_targets))
    if reference == "measured":
        assert gap < 1e-4
    else:
        assert gap > 2e-3
    moved.close()
    fresh.close()


def test_a_measured_step_moves_the_real_tip_toward_the_goal_and_a_zero_step_holds_it():
    env = _measured_env()
    u = env.unwrapped
    env.reset(seed=0)
    start = u.robot.tip_pose()[0].copy()
    d0 = np.linalg.norm(u.goal - start)
    for _ in range(5):
        gap = u.goal - u.robot.tip_pose()[0]
        env.step(np.append(np.clip(gap / u.config.cartesian_step, -1, 1), -1.0)
                 .astype(np.float32))
    assert np.linalg.norm(u.goal - u.robot.tip_pose()[0]) < d0 - 0.03
    # stepping from the measured joints could creep under gravity; it does not
    held = u.robot.tip_pose()[0].copy()
    for _ in range(30):
        env.step(np.array([0.0, 0.0, 0.0, -1.0], np.float32))
    assert np.linalg.norm(u.robot.tip_pose()[0] - held) < 2e-3
    env.close()


def test_the_reference_is_part_of_the_policys_interface():
    from h2r_pipeline.robot_imitation.env import LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS
    kw = interface_kwargs(LEARNABLE_CARTESIAN_MEASURED_ENV_KWARGS)
    assert kw == {"action_mode": "cartesian", "cartesian_reference": "measured"}
    env = evaluation_env_factory("reach", n_objects=3, **kw)()
    assert env.unwrapped.config.cartesian_reference == "measured"
    env.close()
    with pytest.raises(ValueError, match="cartesian_reference must be one of"):
        make_env("reach", n_objects=3, action_mode="cartesian", cartesian_reference="goal")


def _drive_onto_the_target_with_suction_on(env, seed: int) -> dict:
    """Move the tip straight at the target's top with the suction signal at +1 for 60 steps:
    how often the cup touched the target, held it, and had suction on."""
    u = env.unwrapped
    env.reset(seed=seed)
    seen = {"contact": 0, "held": 0, "suction": 0}
    for _ in range(60):
        gap = u.goal - u.robot.tip_pose()[0]
        a = np.append(np.clip(gap / u.config.cartesian_step, -1, 1), 1.0)
        *_, term, trunc, info = env.step(a.astype(np.float32))
        for key in seen:
            seen[key] += bool(info[key])
        if term or trunc:
            break
    return seen


def test_without_reach_suction_the_cup_touches_the_target_but_never_grabs_it():
    """``reach_suction=False``: the same drive that grabs the target with suction only
    touches it without; the option is part of the policy's interface."""
    from h2r_pipeline.robot_imitation.env import LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS
    kw = interface_kwargs(LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS)
    assert kw == {"action_mode": "cartesian", "cartesian_reference": "measured",
                  "reach_suction": False}
    assert ENV_VARIANTS["learnable_cartesian_measured_nosuction"] is \
        LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS
    evaluated = evaluation_env_factory("reach", n_objects=3, **kw)()
    assert not evaluated.unwrapped.config.reach_suction
    evaluated.close()
    # success does not end these episodes, so the cup stays on the target after the touch
    plain = make_env("reach", n_objects=5, obs_noise=False, terminate_on_success=False,
                     action_mode="cartesian", cartesian_reference="measured")
    off = make_env("reach", n_objects=5, obs_noise=False, terminate_on_success=False, **kw)
    try:
        with_suction = _drive_onto_the_target_with_suction_on(plain, seed=2)
        without = _drive_onto_the_target_with_suction_on(off, seed=2)
    finally:
        plain.close()
        off.close()
    assert with_suction["held"] > 0
    assert without["contact"] > 0
    assert without["held"] == 0 and without["suction"] == 0


def test_reach_suction_off_leaves_the_other_tasks_suction_alone():
    env = make_env("pick", n_objects=3, action_mode="cartesian", reach_suction=False)
    env.reset(seed=0)
    *_, info = env.step(np.array([0.0, 0.0, 0.0, 1.0], np.float32))
    assert info["suction"]
    env.close()
