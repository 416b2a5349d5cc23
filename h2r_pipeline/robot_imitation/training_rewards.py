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
target is worth 0.04 at 30 cm, 0.11 at 10 cm and 0.26 at 4 cm (the goal reward: 0.02 anywhere). It reads only ``info`` (``distance``, ``contact``, ``is_success``,
``collision``), so the env, its tables and every evaluation are unchanged; a policy records
the option in ``policy.json``'s ``env_kwargs`` and ``env.interface_kwargs`` drops it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym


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


#: the training reward options: name -> reward of a step's info (None: the env's own)
TRAINING_REWARDS: dict[str, DenseGoalReward | None] = {"env": None,
                                                       "dense_goal": DenseGoalReward()}


def check_training_reward(name: str) -> str:
    """``name`` if it is a training reward option, else a ValueError listing them."""
    if name not in TRAINING_REWARDS:
        raise ValueError(f"training_reward must be one of {', '.join(TRAINING_REWARDS)}, "
                         f"got {name!r}")
    return name


class TrainingReward(gym.Wrapper):
    """The env with its reward replaced by a training reward option; the env's own reward is
    kept in ``info["env_reward"]``."""

    def __init__(self, env: gym.Env, reward: DenseGoalReward) -> None:
        super().__init__(env)
        self.reward_fn = reward

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "env_reward": float(reward)}
        return obs, float(self.reward_fn(info)), terminated, truncated, info


def wrap_training_reward(env: gym.Env, name: str) -> gym.Env:
    """``env`` with the training reward ``name`` (``"env"``: unchanged)."""
    reward = TRAINING_REWARDS[check_training_reward(name)]
    return env if reward is None else TrainingReward(env, reward)
