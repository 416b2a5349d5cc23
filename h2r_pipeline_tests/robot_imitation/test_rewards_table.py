"""Each term of the reward and penalty table (Table 2) and the total of Eq. (7) on constructed states."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from h2r_pipeline.robot_imitation import rewards as rw

CFG = rw.RewardConfig()
LOW, HIGH, CENTRE = np.array([-0.3, -0.8, -0.05]), np.array([0.3, -0.2, 0.7]), np.array(
    [0.0, -0.5, 0.0])


def _inputs(**kw) -> rw.RewardInputs:
    base = dict(
        p_e=np.array([0.0, -0.5, 0.2]), p_grasp=np.array([0.0, -0.5, 0.04]),
        p_o=np.array([0.0, -0.5, 0.02]), p_g=np.array([0.1, -0.5, 0.17]), distance=0.18,
        ee_roll=math.pi, ee_pitch=0.0, obj_roll=0.0, obj_pitch=0.0, v_o=np.zeros(3),
        contact=False, suction_on=False, collision=None, timeout=False, a_t=np.zeros(7),
        a_t1=np.zeros(7), a_t2=np.zeros(7), ws_low=LOW, ws_high=HIGH, ws_centre=CENTRE,
        tau_d=0.02)
    base.update(kw)
    return rw.RewardInputs(**base)


def test_approach_reward_is_its_weight_sum_at_the_object_and_decays_with_distance():
    at = rw.r_approach(CFG, np.zeros(3), np.zeros(3), math.pi, 0.0)
    assert at == pytest.approx(sum(CFG.w_approach_initial))
    far = rw.r_approach(CFG, np.array([0.3, 0, 0.1]), np.zeros(3), math.pi, 0.0)
    assert 0 < far < at


def test_approach_reward_prefers_a_downward_tool_and_anneals_its_distance_weight():
    down = rw.r_approach(CFG, np.zeros(3), np.zeros(3), -math.pi, 0.0)  # -pi is also down
    tilted = rw.r_approach(CFG, np.zeros(3), np.zeros(3), math.pi - 0.5, 0.3)
    assert down == pytest.approx(sum(CFG.w_approach_initial)) and tilted < down
    late = rw.r_approach(CFG, np.zeros(3), np.zeros(3), math.pi, 0.0, progress=1.0)
    assert late == pytest.approx(sum(CFG.w_approach_final))


def test_interaction_reward_is_zero_without_contact_and_grows_toward_the_goal():
    assert rw.r_interaction(CFG, 0.0, contact=False, tau_d=0.02) == 0.0
    near = rw.r_interaction(CFG, 0.01, contact=True, tau_d=0.02)
    far = rw.r_interaction(CFG, 0.2, contact=True, tau_d=0.02)
    assert near > far > 0
    assert rw.r_interaction(CFG, 0.0, True, 0.02) == pytest.approx(sum(CFG.w_interaction))


def test_authors_interaction_uses_the_success_threshold_as_its_fine_scale():
    cfg = rw.RewardConfig.authors()
    r1 = rw.r_interaction(cfg, 0.02, True, tau_d=0.01)
    r4 = rw.r_interaction(cfg, 0.02, True, tau_d=0.04)
    assert r4 > r1


def test_alignment_reward_only_for_motion_toward_the_goal():
    toward = rw.r_alignment(CFG, np.array([0.3, 0, 0]), np.array([1.0, 0, 0]))
    assert toward == pytest.approx(CFG.w_alignment)  # capped at w5
    assert rw.r_alignment(CFG, np.array([-0.3, 0, 0]), np.array([1.0, 0, 0])) == 0.0
    assert rw.r_alignment(CFG, np.array([0.001, 0, 0]), np.array([1.0, 0, 0])) == 0.0
    slow = rw.r_alignment(CFG, np.array([0.05, 0, 0]), np.array([1.0, 0, 0]))
    assert 0 < slow < toward


def test_collision_penalty_is_graded_by_what_was_hit():
    assert rw.c_collision(CFG, "ground") == 3.0
    assert rw.c_collision(CFG, "self") == 3.0
    assert rw.c_collision(CFG, "object") == 1.5
    assert rw.c_collision(CFG, None) == 0.0


def test_step_limit_penalty_applies_only_at_timeout():
    assert rw.c_step_limit(CFG, True) == 2.0
    assert rw.c_step_limit(CFG, False) == 0.0


def test_end_effector_inclination_penalty_is_zero_pointing_down_and_grows_with_tilt():
    assert rw.c_ee_inclination(CFG, math.pi, 0.0) == pytest.approx(0.0)
    assert rw.c_ee_inclination(CFG, -math.pi, 0.0) == pytest.approx(0.0, abs=1e-12)
    small = rw.c_ee_inclination(CFG, math.pi - 0.1, 0.0)
    big = rw.c_ee_inclination(CFG, math.pi - 0.1, 0.4)  # pitch adds, it does not subtract
    assert 0 < small < big
    assert big == pytest.approx(CFG.w_ee_inclination * 0.5)


def test_action_smoothness_penalty_is_the_weighted_second_difference():
    a = np.ones(7)
    assert rw.c_action_smoothness(CFG, a, a, a) == 0.0
    a_t, a_t1, a_t2 = np.zeros(7), np.zeros(7), np.zeros(7)
    a_t[0] = 1.0
    a_t2[0] = 1.0
    assert rw.c_action_smoothness(CFG, a_t, a_t1, a_t2) == pytest.approx(0.05 * 2.0)


def test_object_inclination_penalty_starts_beyond_the_tilt_threshold():
    assert rw.c_object_inclination(CFG, math.radians(7.0), 0.0) == 0.0
    tilted = rw.c_object_inclination(CFG, math.radians(20.0), math.radians(5.0))
    assert tilted == pytest.approx(math.radians(25.0))


def test_workspace_penalty_applies_when_object_or_tool_leaves_the_table_area():
    inside = rw.c_workspace(CFG, np.array([0, -0.5, 0]), np.array([0.1, -0.5, 0.2]), LOW, HIGH,
                            CENTRE)
    assert inside == 0.0
    out = rw.c_workspace(CFG, np.array([0, -0.5, 0]), np.array([0.35, -0.5, 0.2]), LOW, HIGH,
                         CENTRE)
    d = np.linalg.norm([0, 0, 0]) + np.linalg.norm([0.35, 0, 0.2])
    assert out == pytest.approx(d / CFG.sigma_workspace)


def test_total_is_rewards_minus_penalties_over_ten():
    s = _inputs(contact=True, collision="object", v_o=np.array([0.1, 0, 0.1]))
    total, terms = rw.compute_reward(CFG, s)
    gain = terms["r_approach"] + terms["r_interaction"] + terms["r_alignment"]
    loss = sum(terms[n] for n in rw.TERM_NAMES[3:])
    assert terms["c_collision"] == 1.5 and terms["r_interaction"] > 0
    assert total == pytest.approx((gain - loss) / 10.0)
    assert set(terms) == set(rw.TERM_NAMES)


def test_penalties_lower_the_total_and_contact_gates_the_interaction_term():
    clean, _ = rw.compute_reward(CFG, _inputs(contact=True))
    hit, _ = rw.compute_reward(CFG, _inputs(contact=True, collision="ground", timeout=True))
    assert hit == pytest.approx(clean - (3.0 + 2.0) / 10.0)
    _, no_contact = rw.compute_reward(CFG, _inputs(contact=False))
    assert no_contact["r_interaction"] == 0.0


def test_success_keeps_interaction_zeroes_approach_and_triples_alignment():
    total, terms = rw.compute_reward(CFG, _inputs(success=True, prev_r_interaction=4.2,
                                                  contact=True))
    assert terms["r_approach"] == 0.0
    assert terms["r_interaction"] == 4.2
    assert terms["r_alignment"] == pytest.approx(3 * CFG.w_alignment)
    assert total == pytest.approx((4.2 + 3 * 0.8 - terms["c_ee_inclination"]) / 10.0)


def test_reach_has_no_alignment_term_and_authors_variant_fixes_the_success_reward():
    _, terms = rw.compute_reward(CFG, _inputs(v_o=np.array([0.2, 0, 0.3]), transport=False))
    assert terms["r_alignment"] == 0.0
    total, _ = rw.compute_reward(rw.RewardConfig.authors(), _inputs(success=True))
    assert total == 1.1
    assert rw.RewardConfig.named("paper") == CFG
    with pytest.raises(ValueError, match="unknown reward config"):
        rw.RewardConfig.named("nope")


def test_suction_bonus_of_the_authors_variant_rewards_suction_during_approach():
    cfg = replace(CFG, w_suction_bonus=0.1)
    on = rw.r_approach(cfg, np.zeros(3), np.ones(3), math.pi, 0.0, suction_on=True)
    off = rw.r_approach(cfg, np.zeros(3), np.ones(3), math.pi, 0.0, suction_on=False)
    assert on - off == pytest.approx(0.1)


def test_paper_weights_are_the_numbers_printed_in_table_2():
    """Pinned to the paper's Table 2 and Eq. (7) text, not to ``RewardConfig()`` itself."""
    paper = rw.RewardConfig.named("paper")
    assert paper.w_approach_initial == (1.3, 0.2, 0.15)
    assert paper.w_approach_final == (0.325, 0.2, 0.15)
    assert paper.w_interaction == (2.0, 3.0)
    assert paper.lambda_interaction[0] > paper.lambda_interaction[1]  # lambda_3 >> lambda_4
    assert paper.w_alignment == 0.8
    assert (paper.c_collision_ground_self, paper.c_collision_object) == (3.0, 1.5)
    assert paper.c_step_limit == 2.0
    assert paper.w_action_smoothness == 0.05
    # the weight column of every other penalty (c_c, c_s, c_e, c_o, c_w) is 1.0
    assert paper.penalty_weights == (1.0,) * 6
    assert paper.scale == 10.0  # "normalize the total reward r_t by a scale factor of 10"


GOAL = rw.RewardConfig.goal()


def test_goal_reward_pays_most_for_holding_the_goal_and_never_goes_below_a_collision():
    """The learnable form (not Table 2): success outpays hovering in contact just outside
    tau_d, a nearer end-effector pays more, and every step is in [-0.3, 3]."""
    reach = dict(transport=False, p_e=np.array([0.0, -0.5, 0.065]))
    hover = rw.compute_reward(GOAL, _inputs(distance=0.025, contact=True, **reach))[0]
    held = rw.compute_reward(GOAL, _inputs(distance=0.005, contact=True, success=True,
                                           **reach))[0]
    far = rw.compute_reward(GOAL, _inputs(distance=0.3, **reach))[0]
    farther = rw.compute_reward(GOAL, _inputs(distance=0.5, **reach))[0]
    assert held > hover + 1.0 > far + 1.0 and far > farther >= 0.0
    hit = rw.compute_reward(GOAL, _inputs(distance=2.0, collision="ground", **reach))[0]
    assert hit == pytest.approx(-CFG.c_collision_ground_self / CFG.scale)
    # Table 2 itself: hovering in contact pays about as much as the success step
    t2_hover = rw.compute_reward(CFG, _inputs(distance=0.025, contact=True, **reach))[0]
    t2_success = rw.compute_reward(CFG, _inputs(distance=0.005, contact=True, success=True,
                                                prev_r_interaction=3.0, **reach))[0]
    assert t2_hover > 0.3 and t2_success < 2 * t2_hover


def test_goal_reward_of_a_transport_task_leads_to_the_object_then_to_the_goal():
    approach_far = rw.compute_reward(GOAL, _inputs(p_e=np.array([0.0, -0.5, 0.5])))[0]
    approach_near = rw.compute_reward(GOAL, _inputs())[0]
    held = rw.compute_reward(GOAL, _inputs(contact=True))[0]
    assert approach_far < approach_near <= 0.5 < held
