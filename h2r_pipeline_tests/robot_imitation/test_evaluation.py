"""Evaluation maths on constructed episodes, and the after-the-fact thresholds on the real env."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation.env_factory import make_env
from h2r_pipeline.robot_imitation.planner import ScriptedPlanner


def test_wilson_interval_matches_known_values():
    lo, hi = E.wilson_interval(8, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)
    lo, hi = E.wilson_interval(0, 100)
    assert lo == 0.0 and round(hi, 4) == 0.0370
    lo, hi = E.wilson_interval(100, 100)
    assert round(lo, 4) == 0.9630 and hi == 1.0
    assert E.wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="0 <= k <= n"):
        E.wilson_interval(5, 3)


def test_discounted_return_sums_gamma_powers():
    assert E.discounted_return([1.0, 1.0, 1.0], gamma=0.5) == pytest.approx(1.75)
    assert E.discounted_return([], gamma=0.9) == 0.0


def test_threshold_outcomes_need_the_hold_steps_in_a_row_within_each_threshold():
    inf = math.inf
    rewards = [0.1] * 9
    # sub-goals complete from step 1; within 1.5 cm for steps 1-2, broken at 3, 4-8 within 1.5
    ready = [inf, 0.015, 0.015, 0.03, 0.015, 0.015, 0.015, 0.035, 0.015]
    out = E.episode_threshold_outcomes(rewards, ready, [0.01, 0.02, 0.04], gamma=1.0,
                                       hold_steps=3)
    assert out[0.01] == {"success": False, "single_step": False, "length": 9,
                         "return": pytest.approx(0.9)}
    # 2 cm: the run 4-6 is the first of 3 in a row (steps 1-2 are only two)
    assert out[0.02] == {"success": True, "single_step": True, "length": 7,
                         "return": pytest.approx(0.7)}
    # 4 cm: steps 1-3 are within it
    assert out[0.04] == {"success": True, "single_step": True, "length": 4,
                         "return": pytest.approx(0.4)}
    # one step is the single-step definition: the first hit ends the episode
    assert E.episode_threshold_outcomes(rewards, ready, [0.02], 1.0, hold_steps=1)[0.02][
        "length"] == 2
    # a hold of 10 (the authors') fails an object that crosses the goal for 5 steps
    crossing = [inf] * 3 + [0.01] * 5 + [0.05] * 12
    held = E.episode_threshold_outcomes([0.0] * 20, crossing, [0.02])[0.02]
    assert held["success"] is False and held["single_step"] is True
    with pytest.raises(ValueError, match="differ in length"):
        E.episode_threshold_outcomes([0.1], [0.1, 0.2], [0.02])


def _constructed_episodes() -> pd.DataFrame:
    rows = []
    # 10 episodes: best errors 0.5, 1.5, 2.5, ... 9.5 cm; return = -best (cm)
    for i in range(10):
        err_cm = i + 0.5
        row = {"episode": i}
        for t in (1, 2, 3, 4):
            ok = err_cm <= t
            row[f"success_{t}cm"] = ok
            row[f"single_step_{t}cm"] = err_cm <= t + 1
            row[f"return_{t}cm"] = -err_cm
            row[f"length_{t}cm"] = 10 if ok else 100
        rows.append(row)
    return pd.DataFrame(rows)


def test_threshold_table_rows_are_table7_success_rates_with_wilson_bounds():
    table = E.threshold_table(_constructed_episodes(), algorithm="td3", action="pick",
                              checkpoint_sha256="abc")
    assert list(table.columns) == list(E.TABLE_COLUMNS)
    assert table["threshold_cm"].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert table["success_rate"].tolist() == [0.1, 0.2, 0.3, 0.4]
    assert table["single_step_success_rate"].tolist() == [0.2, 0.3, 0.4, 0.5]
    lo, hi = E.wilson_interval(2, 10)
    row = table.iloc[1]
    assert (row.wilson_low, row.wilson_high) == (pytest.approx(lo), pytest.approx(hi))
    assert row.mean_episode_length == pytest.approx(0.2 * 10 + 0.8 * 100)
    assert row.avg_discounted_return == pytest.approx(-5.0)
    assert set(table["episodes"]) == {10} and set(table["checkpoint_sha256"]) == {"abc"}


class PlannerPolicy:
    """The scripted planner behind ``act(obs)``, for evaluating on the real env."""

    algorithm, action, sha256 = "planner", "reach", None

    def __init__(self, env):
        self.env = env
        self.planner = ScriptedPlanner(env)

    def act(self, obs):
        if self.env.unwrapped.steps == 0:
            self.planner.reset()
        return self.planner.act()


def test_threshold_table_wilson_bounds_over_100_episodes_are_the_known_values():
    episodes = pd.DataFrame({f"{k}_{t}cm": [i < 93 for i in range(100)] if k == "success" else
                             [10] * 100 for t in (1, 2, 3, 4) for k in ("success", "return",
                                                                          "length")})
    row = E.threshold_table(episodes).iloc[0]
    # Wilson 95% interval of 93/100 (z = 1.96)
    assert row.success_rate == 0.93
    assert (round(row.wilson_low, 4), round(row.wilson_high, 4)) == (0.8625, 0.9657)
    assert row.wilson_low < row.success_rate < row.wilson_high


def _planner_eval(tau_d: float, thresholds_cm, n: int):
    env = E.evaluation_env_factory("reach", n_objects=19, tau_d=tau_d)()
    return E.rollout_episodes(PlannerPolicy(env), lambda: env, n_episodes=n, seed=7,
                              thresholds_cm=thresholds_cm)


def test_after_the_fact_success_at_2cm_equals_the_env_run_at_2cm():
    strict = _planner_eval(0.01, (1, 2, 3, 4), 4)
    at_2cm = _planner_eval(0.02, (2,), 4)
    assert strict["success_2cm"].tolist() == at_2cm["env_success"].tolist()
    assert strict["length_2cm"].tolist() == at_2cm["steps"].tolist()
    # returns come from the strictest env's rewards (Table 2's goal terms read its tau_d), so
    # at a looser tau they match the env run at it only up to those terms
    np.testing.assert_allclose(strict["return_2cm"], at_2cm["discounted_return"], rtol=0.05)
    np.testing.assert_allclose(strict["return_1cm"].where(strict["success_1cm"]),
                               strict["discounted_return"].where(strict["success_1cm"]),
                               atol=1e-6)
    # looser thresholds never succeed less often than stricter ones
    rates = [strict[f"success_{t}cm"].mean() for t in (1, 2, 3, 4)]
    assert rates == sorted(rates)


def test_evaluate_policy_thresholds_on_the_env_and_guard_against_a_loose_env():
    def still(obs):
        return np.zeros(7, dtype=np.float32)

    table, episodes = E.evaluate_policy_thresholds(
        still, E.evaluation_env_factory("reach", max_steps=15), n_episodes=3, seed=0,
        algorithm="still", action="reach", return_episodes=True)
    assert len(table) == 4 and (table["episodes"] == 3).all()
    assert (table["success_rate"] == 0.0).all()
    assert (episodes["steps"] == 15).all() and (episodes["termination_reason"] == "timeout").all()
    with pytest.raises(ValueError, match="looser than the strictest"):
        E.evaluate_policy_thresholds(still, lambda: make_env("reach", tau_d=0.02),
                                     n_episodes=1)
    with pytest.raises(ValueError, match="hold of 10 steps, got success_hold_steps=1"):
        E.evaluate_policy_thresholds(still, lambda: make_env("reach", tau_d=0.01),
                                     n_episodes=1)


def test_plots_write_png_files(tmp_path):
    curve = pd.DataFrame({"episode": np.arange(1, 101), "return": np.linspace(-3, 2, 100)})
    paths = [
        E.plot_training_curves({"td3": curve, "sac": curve.assign(**{"return": -curve["return"]})},
                               tmp_path / "curves.png", title="reach"),
        E.plot_return_boxplots({"td3": [0.1, 0.3, 0.2], "ppo": [-0.1, 0.0, 0.05]},
                               tmp_path / "box.png"),
        E.plot_success_rates(E.threshold_table(_constructed_episodes()), tmp_path / "bars.png"),
    ]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_moving_average_is_a_trailing_mean():
    np.testing.assert_allclose(E.moving_average([1, 2, 3, 4], 2), [1, 1.5, 2.5, 3.5])


def test_an_evaluation_is_read_back_only_for_the_same_weights_scenes_and_code(tmp_path):
    import torch as th

    from h2r_pipeline.robot_imitation.policy import Policy

    th.manual_seed(0)
    actor = th.nn.Sequential(th.nn.Linear(37, 7), th.nn.Tanh())
    policy = Policy(actor, None, {"algorithm": "td3", "action": "reach"})
    cache = tmp_path / "cache"
    first, hit = E.cached_rollouts(policy, "reach", 2, 100_000, 4, [cache])
    assert not hit and len(list(cache.glob("*.parquet"))) == 1
    again, hit = E.cached_rollouts(policy, "reach", 2, 100_000, 4, [cache])
    assert hit
    pd.testing.assert_frame_equal(first, again)
    # other scenes, or other weights: rolled out afresh
    assert not E.cached_rollouts(policy, "reach", 2, 100_002, 4, [cache])[1]
    with th.no_grad():
        actor[0].weight.add_(0.1)
    assert not E.cached_rollouts(policy, "reach", 2, 100_000, 4, [cache])[1]
    assert E.evaluation_key("a", 2, 0, 4) != E.evaluation_key("b", 2, 0, 4)


def test_table7_rollouts_run_a_cartesian_policy_in_its_own_action_mode(tmp_path):
    """``cached_rollouts`` (Table 7, commit_comparison) builds each policy's env with its
    interface (``policy_env_factory``): the committed Cartesian reach policy gets the 4-d tip
    action and the measured reference, a joint policy the paper's 7-d action."""
    from h2r_pipeline.robot_imitation.policy import load_policy
    from h2r_pipeline.settings import REPO_ROOT

    policy = load_policy(REPO_ROOT / "data" / "policies" / "reach" / "sac_scratch")
    env = E.policy_env_factory(policy, "reach", n_objects=4)()
    try:
        assert env.action_space.shape == (4,)
        assert env.unwrapped.config.cartesian_reference == "measured"
        assert env.unwrapped.config.success_hold_steps == E.SUCCESS_HOLD_STEPS
    finally:
        env.close()
    episodes, hit = E.cached_rollouts(policy, "reach", 1, 100_000, 4, [tmp_path])
    assert not hit and len(episodes) == 1 and episodes["steps"].iloc[0] > 0
    joint = E.policy_env_factory(object(), "reach", n_objects=4)()
    try:
        assert joint.action_space.shape == (7,)
    finally:
        joint.close()
