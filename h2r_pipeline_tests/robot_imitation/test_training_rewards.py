"""The training reward option: it replaces the reward while training, from the step's info,
and never reaches the evaluation env."""

import json

import numpy as np
import pytest
from tiny_rl import SMALL_ENV, tiny_config

from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation import training_rewards as R
from h2r_pipeline.robot_imitation.env import (
    LEARNABLE_CARTESIAN_ENV_KWARGS,
    LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS,
    LEARNABLE_ENV_KWARGS,
    interface_kwargs,
)
from h2r_pipeline.robot_imitation.env_factory import make_env
from h2r_pipeline.robot_imitation.planner import ScriptedPlanner


def test_dense_goal_reward_pays_the_info_terms_and_keeps_the_env_reward():
    kwargs = {**SMALL_ENV, **LEARNABLE_CARTESIAN_ENV_KWARGS}
    plain = make_env("reach", **kwargs)
    shaped = make_env("reach", training_reward="dense_goal", **kwargs)
    plain.reset(seed=3)
    shaped.reset(seed=3)
    fn = R.TRAINING_REWARDS["dense_goal"]
    rng = np.random.default_rng(0)
    for _ in range(15):
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        obs_p, r_p, term_p, trunc_p, info_p = plain.step(a)
        obs_s, r_s, term_s, trunc_s, info_s = shaped.step(a)
        assert np.array_equal(obs_p, obs_s) and (term_p, trunc_p) == (term_s, trunc_s)
        assert info_s["env_reward"] == pytest.approx(r_p)  # the env's own, kept
        assert r_s == pytest.approx(fn(info_s))
        d = info_s["distance"]
        floor = max(0.0, 1 - d / fn.linear_range) + np.exp(-d / fn.fine_scale)
        assert r_s >= floor - fn.object_penalty - 1e-9
        if term_p or trunc_p:
            break
    plain.close()
    shaped.close()
    # nearer pays more; touching and success add their bonuses
    far, near = fn({"distance": 0.30}), fn({"distance": 0.04})
    assert near > far > 0
    assert fn({"distance": 0.01, "contact": True, "is_success": True}) == pytest.approx(
        fn({"distance": 0.01}) + fn.contact_bonus + fn.success_bonus)


def test_progress_goal_reward_pays_the_step_toward_the_goal_and_charges_failures():
    kwargs = {**SMALL_ENV, **LEARNABLE_CARTESIAN_ENV_KWARGS}
    env = make_env("reach", training_reward="progress_goal", **kwargs)
    fn = R.TRAINING_REWARDS["progress_goal"]
    _, info = env.reset(seed=5)
    previous = info["distance"]
    moved_closer = False
    for _ in range(12):
        # straight down toward the target's top from the home pose
        _, r, term, trunc, info = env.step(np.array([0.0, 0.0, -1.0, -1.0], np.float32))
        expected = (previous - info["distance"]) / fn.progress_unit
        expected += fn.contact_bonus * info["contact"] + fn.success_bonus * info["is_success"]
        expected -= fn.object_penalty * (info["collision"] == "object")
        expected -= fn.failure_penalty * (info["termination_reason"] in R.FAILURES)
        assert r == pytest.approx(expected)
        moved_closer |= info["distance"] < previous
        previous = info["distance"]
        if term or trunc:
            break
    env.close()
    assert moved_closer
    assert fn({"distance": 0.1, "termination_reason": "workspace"}, 0.1) == -fn.failure_penalty
    assert fn({"distance": 0.08}, 0.1) == pytest.approx(1.0)  # a full 2 cm step earns 1


def test_progress_smooth_charges_the_change_of_the_tip_action():
    kwargs = {**SMALL_ENV, **LEARNABLE_CARTESIAN_ENV_KWARGS}
    plain = make_env("reach", training_reward="progress_goal", **kwargs)
    smooth = make_env("reach", training_reward="progress_smooth", **kwargs)
    fn = R.TRAINING_REWARDS["progress_smooth"]
    plain.reset(seed=2)
    smooth.reset(seed=2)
    actions = [[0.0, 0.0, -1.0, -1.0], [0.0, 0.0, -1.0, -1.0], [1.0, 0.0, 1.0, 1.0],
               [-1.0, 0.0, 1.0, -1.0]]
    previous = None
    for a in actions:
        a = np.array(a, np.float32)
        _, r_p, *_ = plain.step(a)
        _, r_s, term, trunc, _ = smooth.step(a)
        change = 0.0 if previous is None else float(np.sum((a[:3] - previous) ** 2))
        assert r_s == pytest.approx(r_p - fn.smooth_penalty * change)  # suction is free
        previous = a[:3]
        if term or trunc:
            break
    plain.close()
    smooth.close()


def test_progress_funnel_pays_progress_toward_a_funnel_above_the_target():
    fn = R.TRAINING_REWARDS["progress_funnel"]
    top = np.array([0.1, -0.5, 0.03])

    def at(offset):
        return fn.funnel_distance({"task": "reach", "goal": top, "tip": top + np.array(offset),
                                   "distance": float(np.linalg.norm(offset))})

    assert at([0.0, 0.0, 0.0]) == pytest.approx(0.0)
    assert at([0.0, 0.0, 0.01]) == pytest.approx(0.01)  # over the top: the task error
    # 10 cm to the side: at the rim's height only the horizontal gap counts; down beside the
    # target (where a sideways approach pushes it) the tip is also 5 cm below the funnel
    assert at([0.1, 0.0, fn.hover]) == pytest.approx(0.1)
    assert at([0.1, 0.0, 0.0]) == pytest.approx(np.hypot(0.1, fn.hover))
    assert at([0.1, 0.0, 0.0]) > at([0.1, 0.0, fn.hover])
    # transport tasks keep the task error
    assert fn.funnel_distance({"task": "pick", "goal": top, "tip": top,
                               "distance": 0.2}) == 0.2

    kwargs = {**SMALL_ENV, **LEARNABLE_CARTESIAN_ENV_KWARGS}
    env = make_env("reach", training_reward="progress_funnel", **kwargs)
    _, info = env.reset(seed=5)
    previous = fn.funnel_distance(info)
    for _ in range(8):
        _, r, term, trunc, info = env.step(np.array([0.0, 0.0, -1.0, -1.0], np.float32))
        now = fn.funnel_distance(info)
        expected = (previous - now) / fn.progress_unit
        expected += fn.contact_bonus * info["contact"] + fn.success_bonus * info["is_success"]
        expected -= fn.object_penalty * (info["collision"] == "object")
        expected -= fn.failure_penalty * (info["termination_reason"] in R.FAILURES)
        assert r == pytest.approx(expected)
        previous = now
        if term or trunc:
            break
    env.close()


def test_progress_funnel_touch_pays_no_bonus_for_holding_the_reach_target():
    """Holding the target by suction off its centre froze the error; only touching pays."""
    touch, funnel = R.TRAINING_REWARDS["progress_funnel_touch"], R.TRAINING_REWARDS["progress_funnel"]
    step = {"task": "reach", "contact": True, "is_success": True, "distance": 0.01}
    bonus = funnel.contact_bonus + funnel.success_bonus
    assert funnel({**step, "held": True}, 0.01) == pytest.approx(bonus)
    assert touch({**step, "held": True}, 0.01) == pytest.approx(0.0)
    assert touch({**step, "held": False}, 0.01) == pytest.approx(bonus)
    assert touch({**step, "task": "pick", "held": True}, 0.01) == pytest.approx(bonus)
    # in a real env: suction on while touching the target grabs it, and the bonus goes
    kwargs = {**SMALL_ENV, **LEARNABLE_CARTESIAN_ENV_KWARGS, "obs_noise": False}
    env = make_env("reach", training_reward="progress_funnel_touch", **kwargs)
    _, info = env.reset(seed=5)
    u = env.unwrapped
    for _ in range(60):
        gap = u.goal - u.robot.tip_pose()[0]
        suction = 1.0 if info["contact"] else -1.0
        _, r, term, trunc, info = env.step(np.append(np.clip(gap / 0.02, -1, 1), suction)
                                           .astype(np.float32))
        if info["held"] or term or trunc:
            break
    assert info["held"]
    _, r, *_ = env.step(np.array([0.0, 0.0, 0.0, 1.0], np.float32))
    assert r <= 0.1  # still held: no contact or success bonus, next to no progress
    env.close()


def test_unknown_training_reward_is_a_clear_error():
    with pytest.raises(ValueError, match="training_reward must be one of"):
        make_env("reach", training_reward="nope", **SMALL_ENV)


def test_a_policy_trained_with_it_records_it_and_is_evaluated_without_it(tmp_path):
    kwargs = {**LEARNABLE_CARTESIAN_ENV_KWARGS, "training_reward": "dense_goal"}
    res = T.train_policy("reach", "sac", tiny_config("sac"), tmp_path, seed=0, total_steps=120,
                         env_kwargs={**kwargs, **SMALL_ENV})
    meta = json.loads((res.policy_path / "policy.json").read_text())
    assert meta["env_kwargs"]["training_reward"] == "dense_goal"
    rebuilt = interface_kwargs(meta["env_kwargs"])
    assert rebuilt == {"action_mode": "cartesian"}
    env = E.evaluation_env_factory("reach", **rebuilt)()
    assert not isinstance(env, R.TrainingReward)
    env.close()


def test_goal_held_bonus_pays_the_env_reward_plus_a_bonus_on_every_held_step():
    kwargs = {**SMALL_ENV, **LEARNABLE_ENV_KWARGS, "max_steps": 100}  # success never ends it
    plain = make_env("put", observation="paper+hold", **kwargs)
    shaped = make_env("put", observation="paper+hold", training_reward="goal_held_bonus",
                      **kwargs)
    fn = R.TRAINING_REWARDS["goal_held_bonus"]
    plain.reset(seed=11)
    shaped.reset(seed=11)
    planner = ScriptedPlanner(shaped)
    paid = []
    for _ in range(100):
        a = planner.act()
        obs_p, r_p, term_p, trunc_p, info_p = plain.step(a)
        obs_s, r_s, term_s, trunc_s, info_s = shaped.step(a)
        assert np.array_equal(obs_p, obs_s) and (term_p, trunc_p) == (term_s, trunc_s)
        assert info_s["env_reward"] == pytest.approx(r_p)
        held = info_s["hold_count"] >= 10  # the observation's count: the same rule
        assert r_s == pytest.approx(r_p + fn.held_bonus * held)
        paid.append(held)
        if term_p or trunc_p:
            break
    plain.close()
    shaped.close()
    # the planner reached the held state and kept it: the bonus starts on its 10th step
    assert any(paid) and not paid[0]
    first = paid.index(True)
    assert all(paid[first:first + 5])
    assert fn(0.5, 9) == 0.5 and fn(0.5, 10) == pytest.approx(0.5 + fn.held_bonus)


def test_progress_funnel_touch_settle_pays_a_bonus_that_grows_with_the_hold_and_resets():
    """A scripted touch-and-hold on the real env: the settle option pays the touch option's
    reward plus 0.5 * min(n, 10) / 10, n the consecutive steps within 2 cm; leaving resets it."""
    kwargs = {**SMALL_ENV, **LEARNABLE_CARTESIAN_MEASURED_NOSUCTION_ENV_KWARGS,
              "obs_noise": False, "max_steps": 100}
    touch = make_env("reach", training_reward="progress_funnel_touch", **kwargs)
    settle = make_env("reach", training_reward="progress_funnel_touch_settle", **kwargs)
    fn = R.TRAINING_REWARDS["progress_funnel_touch_settle"]
    touch.reset(seed=5)
    settle.reset(seed=5)
    u = settle.unwrapped
    bonuses, counts = [], []
    n = 0
    for t in range(80):
        if t < 60:  # go to the target's top and stay there
            gap = u.goal - u.robot.tip_pose()[0]
            a = np.append(np.clip(gap / 0.02, -1, 1), -1.0)
        else:  # then go straight up, away from it
            a = np.array([0.0, 0.0, 1.0, -1.0])
        a = a.astype(np.float32)
        _, r_t, term_t, trunc_t, info_t = touch.step(a)
        _, r_s, term_s, trunc_s, info_s = settle.step(a)
        assert (term_t, trunc_t) == (term_s, trunc_s)
        n = n + 1 if info_s["ready_distance"] <= 0.02 else 0
        bonuses.append(r_s - r_t)
        counts.append(n)
        assert r_s - r_t == pytest.approx(fn.settle_bonus * min(n, 10) / 10, abs=1e-9)
        if term_s or trunc_s:
            break
    touch.close()
    settle.close()
    assert max(counts) >= 10  # the scripted hold reached the 10 steps the evaluation asks for
    first = counts.index(1)
    assert bonuses[first:first + 10] == sorted(bonuses[first:first + 10])  # rising
    assert bonuses[first] == pytest.approx(0.05) and bonuses[first + 9] == pytest.approx(0.5)
    assert counts[-1] == 0 and bonuses[-1] == 0.0  # left the target: reset
