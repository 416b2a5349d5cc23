"""Named training-only rewards (not the paper's Table 2): a wrapper that replaces the env's
reward while training, and never in evaluation or execution.

Why: with the learnable variant's goal reward (``rewards.goal_reward``) the distance term falls
linearly over 1 m, so a 2 cm step toward the target changes the step's reward by 0.02, less
than the observation noise moves it; SAC learned to come within about 11 cm in 10k steps and
never solved a held-out scene (README "Status"). ``"dense_goal"`` keeps the goal reward's shape
(every step positive and at most 4, so a failure that ends the episode forfeits the rest, and
holding the goal is what pays most) but makes the distance terms steeper:

    r = max(0, 1 - d / linear_range) + exp(-d / fine_scale) + contact_bonus * [touching]
        + success_bonus * [success] - object_penalty * [touched a distractor]

with d the task error (reach: tip to the target's top), "touching" the reach sub-goal (the cup
touches the target; transport tasks: the target held) and "success" the training env's rule
(sub-goal done and d <= tau_d). With a 0.5 m range and a 5 cm scale a 2 cm step toward the
target is worth 0.04 at 30 cm, 0.11 at 10 cm and 0.26 at 4 cm (the goal reward: 0.02
anywhere). Every option reads only the step's ``info`` (``distance``, ``contact``,
``is_success``, ``collision``, ``termination_reason``) and action, so the env, its tables and
every evaluation are unchanged; a policy records the option in ``policy.json``'s
``env_kwargs`` and ``env.interface_kwargs`` drops it.
Measured: SAC [64, 64], gamma 0.98, 10k steps, ``learnable_cartesian``: 0/30 held-out scenes at
2 cm, training return 28 -> 67 (a distance term that is positive everywhere makes Q large and
the difference between actions a small part of it).

``"progress_goal"`` pays for progress instead, so that a step's reward depends on its action:

    r = (d_prev - d) / progress_unit + contact_bonus * [touching] + success_bonus * [success]
        - object_penalty * [touched a distractor] - failure_penalty * [failure ended it]

(progress_unit 2 cm: a full tip step straight at the target earns 1). The progress term is a
potential-based shaping term of -d (Ng et al. 1999) plus a small penalty on the distance, so
the shaping alone does not change which policy is best; the bonuses make holding the goal
what pays, and a failure (ground, self collision, joint limit, workspace) costs more than any
approach earns.
Measured (SAC [64, 64], gamma 0.98): 4/30 held-out scenes held 10 steps at 2 cm after 8k
steps, 3/30 after 20k; most failures came within 2-7 cm, or ended with the target pushed off
the table (workspace) or the cup on the table.

Why those failures: the real tip lags and overshoots the commanded one (``cartesian_control``
moves the commanded tip) by up to 6-9 cm when the action flips direction, which saturated,
alternating actions do. A proportional controller on the observation with an approach from
5 cm above held 18/20 scenes with gain 0.3 (93/100 on ``splits.RL_EVALUATION``) and 15/20
with gain 0.7; straight at the target with gain 1, 11/20, 6 of them ending with the target
pushed off the table (``benchmarks/cartesian_reach_controller.py``). ``"progress_smooth"``
adds ``smooth_penalty * |a_t - a_{t-1}|^2`` (tip entries) to ``"progress_goal"``: a steady
approach costs nothing, an oscillation up to 1.2 a step. Measured (the ``progress_goal`` run
continued from its 24.8k-step checkpoint): 8/30 at 32k steps, 5/30 at 40k; at 40k on the 100
held-out seeds 0.25 [0.18, 0.34] at 2 cm, still short of the issue's 0.90 (README "Status").

``"progress_funnel"`` (reach; transport tasks: ``"progress_goal"``) measures the progress term's
error to a funnel above the target's top instead of to the top: with g the horizontal gap
from the tip to the top, the reference height is the top's plus min(hover, slope * g) (5 cm,
a 45 degree cone) and the error is sqrt(g^2 + (z_tip - reference)^2), which is the task
error over the top itself. Why: with the Euclidean error, going down first earns as much as
going across, and SAC's policies did go down early, ending beside the target 3-5 cm below its
top, where a sideways step pushes it (15 of 100 held-out episodes pushed it off the table)
and the cup can touch the table; the hand-written controller that reaches 0.93-1.00 comes in
from 5 cm above. The funnel is a potential like -d, so the shaping does not change which
policy is best at the top; the bonuses and the failure penalty are ``"progress_goal"``'s. It
reads the tip from ``info["tip"]`` and the top from ``info["goal"]``.

``"progress_funnel_touch"`` is ``"progress_funnel"`` with reach's contact and success bonuses
paid only while the target is not held by suction. Why: reach's sub-goal is "touching or
held", so a policy that switched suction on at its first touch was paid the contact bonus on
every step after, wherever on the target it had grabbed; the target then moved with the cup,
the error froze (at 1.6-7.7 cm), and no step could earn progress. SAC with
``"progress_funnel"`` and the ``paper+goal`` observation ended 26 of 30 held-out episodes
holding the target after 30k steps. Evaluation is unchanged (held still counts as touching).

``"progress_funnel_touch_settle"`` adds ``settle_bonus * min(n, 10) / 10`` (0.5 at most) on
every step, with n the consecutive steps with the sub-goal done and the task error within
2 cm (``"goal_held_bonus"``'s count, from ``info["ready_distance"]``; 0 while held by suction),
so staying there pays from its first step and more with each step up to the 10 the
evaluation asks for. Why: every held-out failure of the SAC run from scratch on
``learnable_cartesian_measured_nosuction`` touched the target and came within 0.5-3 cm but did
not stay within 2 cm for 10 steps; ``"progress_funnel_touch"`` pays nothing for staying
beyond the success bonus of each step, which drifting in and out earns too.

``"goal_held_bonus"`` keeps the env's own reward and adds ``held_bonus`` on every step from the
10th consecutive one with the sub-goals complete and the task error within 2 cm on (Table 7's
held state; the count is ``observations.HoldObservation``'s, kept by the wrapper itself from
``info["ready_distance"]``). Why: the committed put fine-tune fails by timeouts, and its
successes need 77-78 of the 100 steps; the learnable env pays for every step within its tau_d
(2 cm) but nothing for the hold the evaluation asks for, so a policy that comes within 2 cm
and drifts out earns nearly what one that settles does. The bonus pays the held state from
the step it is reached, so reaching it sooner and keeping it pay; it is never negative, so a
failure that ends the episode still forfeits the rest. Train it with the ``paper+hold``
observation, where the hold progress is in the state and the bonus is Markov.
Measured (put, TD3 residual fine-tune from ``data/policies/put/bc_start``, the committed put's
recipe, 20k steps): 0.86 [0.78, 0.91] at 2 cm on the 100 held-out scenes, the committed put
0.89 and the start 0.83; the mean episode length stayed 79.7 (committed 79.6): the bonus did
not make the policy finish sooner (README "Status").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from h2r_pipeline.robot_imitation.observations import HOLD_RADIUS_M, HOLD_STEPS


@dataclass(frozen=True)
class DenseGoalReward:
    """Constants of ``"dense_goal"`` (module docstring)."""

    linear_range: float = 0.5
    fine_scale: float = 0.05
    contact_bonus: float = 0.5
    success_bonus: float = 1.5
    object_penalty: float = 0.2

    def __call__(self, info: dict[str, Any]) -> float:
        d = float(info.get("distance", math.inf))
        if not math.isfinite(d):
            d = self.linear_range * 100.0
        r = max(0.0, 1.0 - d / self.linear_range) + math.exp(-d / self.fine_scale)
        r += self.contact_bonus * float(bool(info.get("contact", False)))
        r += self.success_bonus * float(bool(info.get("is_success", False)))
        if info.get("collision") == "object":
            r -= self.object_penalty
        return r


@dataclass(frozen=True)
class ProgressGoalReward:
    """Constants of ``"progress_goal"`` (module docstring); ``__call__`` takes the previous
    step's task error."""

    progress_unit: float = 0.02
    contact_bonus: float = 0.5
    success_bonus: float = 1.5
    object_penalty: float = 0.2
    failure_penalty: float = 10.0
    #: weight of the squared change of the tip action (0: none)
    smooth_penalty: float = 0.0

    def __call__(self, info: dict[str, Any], previous_distance: float,
                 action_change: float = 0.0) -> float:
        d = float(info.get("distance", math.inf))
        r = -self.smooth_penalty * float(action_change)
        if math.isfinite(d) and math.isfinite(previous_distance):
            r += (previous_distance - d) / self.progress_unit
        r += self.contact_bonus * float(bool(info.get("contact", False)))
        r += self.success_bonus * float(bool(info.get("is_success", False)))
        if info.get("collision") == "object":
            r -= self.object_penalty
        if info.get("termination_reason") in FAILURES:
            r -= self.failure_penalty
        return r


@dataclass(frozen=True)
class FunnelProgressReward(ProgressGoalReward):
    """Constants of ``"progress_funnel"`` (module docstring): ``"progress_goal"`` with the
    reach error measured to a funnel above the target's top instead of to the top itself."""

    #: height of the funnel's rim above the target's top (m)
    hover: float = 0.05
    #: rise of the funnel per m of horizontal distance from the top (1: a 45 degree cone)
    funnel_slope: float = 1.0
    #: reach: pay the contact and success bonuses only while the target is not held by
    #: suction (``"progress_funnel_touch"``; module docstring)
    touch_only: bool = False
    #: ``"progress_funnel_touch_settle"``: the most paid a step for settling within the hold
    #: radius (0: none); a step pays settle_bonus * min(n, hold_steps) / hold_steps
    settle_bonus: float = 0.0
    radius: float = HOLD_RADIUS_M
    hold_steps: int = HOLD_STEPS

    def __call__(self, info: dict[str, Any], previous_distance: float,
                 action_change: float = 0.0, hold_count: int = 0) -> float:
        if self.touch_only and info.get("task") == "reach" and info.get("held"):
            info = {**info, "contact": False, "is_success": False}
            hold_count = 0
        settle = self.settle_bonus * min(int(hold_count), self.hold_steps) / self.hold_steps
        return super().__call__(info, previous_distance, action_change) + settle

    def funnel_distance(self, info: dict[str, Any]) -> float:
        """The distance from the tip to the funnel's axis point at its height: the horizontal
        gap and how far the tip is below the funnel (or above it), in quadrature; equal to the
        task error at the top itself. Transport tasks, and steps without a tip: ``distance``."""
        tip, goal = info.get("tip"), info.get("goal")
        if info.get("task") != "reach" or tip is None or goal is None:
            return float(info.get("distance", math.inf))
        gap = float(np.hypot(tip[0] - goal[0], tip[1] - goal[1]))
        rim = goal[2] + min(self.hover, self.funnel_slope * gap)
        return float(math.hypot(gap, tip[2] - rim))


@dataclass(frozen=True)
class HeldBonusReward:
    """Constants of ``"goal_held_bonus"`` (module docstring): the env's reward plus a bonus on
    every step of the held state."""

    held_bonus: float = 1.0
    #: the radius the hold counts within and the hold that earns the bonus (Table 7's rule)
    radius: float = HOLD_RADIUS_M
    hold_steps: int = HOLD_STEPS

    def __call__(self, env_reward: float, hold_count: int) -> float:
        return float(env_reward) + self.held_bonus * float(hold_count >= self.hold_steps)


#: termination reasons that are failures (``env.TERMINATION_REASONS`` less success, timeout)
FAILURES: frozenset[str] = frozenset({"collision_ground", "collision_self", "joint_limit",
                                      "workspace"})

#: the training reward options: name -> reward of a step's info (None: the env's own)
TrainingRewardFn = DenseGoalReward | ProgressGoalReward | HeldBonusReward
TRAINING_REWARDS: dict[str, TrainingRewardFn | None] = {
    "env": None, "dense_goal": DenseGoalReward(), "progress_goal": ProgressGoalReward(),
    "progress_smooth": ProgressGoalReward(smooth_penalty=0.1),
    "progress_funnel": FunnelProgressReward(),
    "progress_funnel_touch": FunnelProgressReward(touch_only=True),
    "progress_funnel_touch_settle": FunnelProgressReward(touch_only=True, settle_bonus=0.5),
    "goal_held_bonus": HeldBonusReward()}


def check_training_reward(name: str) -> str:
    """``name`` if it is a training reward option, else a ValueError listing them."""
    if name not in TRAINING_REWARDS:
        raise ValueError(f"training_reward must be one of {', '.join(TRAINING_REWARDS)}, "
                         f"got {name!r}")
    return name


class TrainingReward(gym.Wrapper):
    """The env with its reward replaced by a training reward option; the env's own reward is
    kept in ``info["env_reward"]``."""

    def __init__(self, env: gym.Env, reward: TrainingRewardFn) -> None:
        super().__init__(env)
        self.reward_fn = reward
        self.previous_distance = math.inf
        #: consecutive steps with the sub-goals complete within the hold radius (2 cm)
        self.hold_count = 0
        self.previous_action: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.previous_distance = self._distance(info)
        self.previous_action = None
        self.hold_count = 0
        return obs, info

    def _distance(self, info: dict[str, Any]) -> float:
        """The error the progress term measures: the task error, or the funnel's."""
        if isinstance(self.reward_fn, FunnelProgressReward):
            return self.reward_fn.funnel_distance(info)
        return float(info.get("distance", math.inf))

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "env_reward": float(reward)}
        tip = np.clip(np.asarray(action, dtype=np.float64).ravel()[:3], -1.0, 1.0)
        change = 0.0 if self.previous_action is None else float(
            np.sum((tip - self.previous_action) ** 2))
        self.previous_action = tip
        distance = self._distance(info)
        radius = getattr(self.reward_fn, "radius", HOLD_RADIUS_M)
        inside = float(info.get("ready_distance", math.inf)) <= radius
        self.hold_count = self.hold_count + 1 if inside else 0
        if isinstance(self.reward_fn, HeldBonusReward):
            shaped = self.reward_fn(reward, self.hold_count)
        elif isinstance(self.reward_fn, FunnelProgressReward):
            shaped = self.reward_fn({**info, "distance": distance}, self.previous_distance,
                                    change, self.hold_count)
        elif isinstance(self.reward_fn, ProgressGoalReward):
            shaped = self.reward_fn(info, self.previous_distance, change)
        else:
            shaped = self.reward_fn(info)
        self.previous_distance = distance
        return obs, float(shaped), terminated, truncated, info


def wrap_training_reward(env: gym.Env, name: str) -> gym.Env:
    """``env`` with the training reward ``name`` (``"env"``: unchanged)."""
    reward = TRAINING_REWARDS[check_training_reward(name)]
    return env if reward is None else TrainingReward(env, reward)
