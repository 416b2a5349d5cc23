"""Named observation options of the env: the paper's 37-d state (Table 1), or it with the
hold progress appended (ours, not the paper's).

Why a hold observation: success is "within tau for ``SUCCESS_HOLD_STEPS`` consecutive steps
with the sub-goals complete" (Table 7's rule), and with the goal reward a step that completes
the hold pays a bonus. Neither is a function of the paper's state, which has no hold count
and cannot tell a passing visit from a settled one; so the critic's target is not Markov.
``"paper+hold"`` appends one number, h = min(n, 10) / 10, where n counts the consecutive steps
so far with the sub-goals complete and the task error within ``HOLD_RADIUS_M`` (2 cm, the
threshold the goals are stated at). It is computed from the env's own ``ready_distance``
(the task error while the sub-goals are complete, inf otherwise), so it does not depend on
the env's tau_d: training (tau_d 2 cm) and evaluation (tau_d 1 cm) see the same feature.

``"paper+goal"`` appends three numbers, tanh((p_g - p_e) / ``GOAL_SCALE_M``) per axis, where
p_g - p_e is read off the observation itself (p_eo + p_og, entries 14-16 and 21-23, times the
table size): a feature of the paper's state, with its noise, not more information. Why: the
paper's blocks are in table sizes, so after the Welford standardisation a 1 cm error from the
goal is a change of about 0.05 in the network's input, and SAC's reach policies that came
within 2-5 cm of the target often pushed on, saturated, in the wrong direction (against the
reachable ring) for the rest of the episode. The squashed vector is about 0.2 at 1 cm and
0.96 at 10 cm. Train it with ``normalize_indices`` = the 37 paper entries (0-36): the
appended entries are already in [-1, 1], and their spread over the first steps (far from
the goal, all near +-1) is too small to divide by.

The options are wrappers around the env (``make_env(..., observation="paper+hold")``), so
the env, its tables and every committed 37-d policy are unchanged.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

#: the observation options: name -> entries appended to the paper's state
OBSERVATIONS: dict[str, int] = {"paper": 0, "paper+hold": 1, "paper+goal": 3}
PAPER_OBSERVATION = "paper"
#: the radius the hold count counts within (the 2 cm of the goals)
HOLD_RADIUS_M = 0.02
#: the hold the success rule asks for (``evaluation.SUCCESS_HOLD_STEPS``)
HOLD_STEPS = 10
#: the tip-to-goal distance (m) at which ``"paper+goal"``'s entries are tanh(1) = 0.76
GOAL_SCALE_M = 0.05
#: where p_eo and p_og lie in the paper's observation (``env.OBS_LAYOUT``)
P_EO, P_OG = slice(14, 17), slice(21, 24)


def check_observation(name: str) -> str:
    """``name`` if it is an observation option, else a ValueError listing them."""
    if name not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}, got {name!r}")
    return name


class HoldObservation(gym.Wrapper):
    """The paper's observation with the hold progress h = min(n, 10) / 10 appended (see the
    module docstring); n restarts at every reset."""

    def __init__(self, env: gym.Env, radius: float = HOLD_RADIUS_M,
                 hold_steps: int = HOLD_STEPS) -> None:
        super().__init__(env)
        self.radius, self.hold_steps = float(radius), int(hold_steps)
        self.count = 0
        size = int(np.prod(env.observation_space.shape)) + 1
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), dtype=np.float32)

    def _with_hold(self, obs: np.ndarray) -> np.ndarray:
        h = min(self.count, self.hold_steps) / self.hold_steps
        return np.append(np.asarray(obs, dtype=np.float32), np.float32(h))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.count = 0
        return self._with_hold(obs), {**info, "hold_count": 0}

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        inside = float(info.get("ready_distance", np.inf)) <= self.radius
        self.count = self.count + 1 if inside else 0
        return (self._with_hold(obs), reward, terminated, truncated,
                {**info, "hold_count": self.count})


class GoalVectorObservation(gym.ObservationWrapper):
    """The paper's observation with tanh((p_g - p_e) / ``GOAL_SCALE_M``) appended (module
    docstring), computed from the observation's own p_eo and p_og."""

    def __init__(self, env: gym.Env, scale: float = GOAL_SCALE_M) -> None:
        super().__init__(env)
        self.scale = float(scale)
        self.table_size = float(env.unwrapped.obs_scale)
        size = int(np.prod(env.observation_space.shape)) + 3
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        to_goal = (obs[P_EO] + obs[P_OG]).astype(np.float64) * self.table_size
        return np.concatenate([obs, np.tanh(to_goal / self.scale).astype(np.float32)])


def wrap_observation(env: gym.Env, name: str) -> gym.Env:
    """``env`` with the observation option ``name`` (``"paper"``: unchanged)."""
    name = check_observation(name)
    if name == "paper+hold":
        return HoldObservation(env)
    if name == "paper+goal":
        return GoalVectorObservation(env)
    return env


def policy_observation(meta: dict[str, Any]) -> str:
    """The observation option a policy was trained with (its ``env_kwargs``; default the
    paper's): what its evaluation and execution envs must give it."""
    return check_observation(str((meta.get("env_kwargs") or {}).get("observation",
                                                                     PAPER_OBSERVATION)))


def actor_input_size(actor: Any) -> int | None:
    """The observation size an exported actor reads (its first Linear's inputs; a residual
    actor's residual, which may read more than its base)."""
    import torch as th

    for m in actor.modules():
        if hasattr(m, "residual") and hasattr(m, "base"):
            return actor_input_size(m.residual)
        if isinstance(m, th.nn.Linear):
            return int(m.in_features)
    return None


def env_for_policy(env: gym.Env, policy: Any) -> gym.Env:
    """``env`` giving ``policy`` the observation it was trained with: wrapped in the
    policy's observation option when the env gives the paper's state and the policy asks
    for more (a policy without ``meta``, e.g. the planner, gets ``env`` as it is). A size
    that still differs is a ValueError naming both."""
    meta = getattr(policy, "meta", None)
    actor = getattr(policy, "actor", None)
    if not isinstance(meta, dict) or actor is None:
        return env
    want = actor_input_size(actor)
    have = int(np.prod(env.observation_space.shape))
    name = policy_observation(meta)
    if want is not None and want != have and name != PAPER_OBSERVATION:
        env = wrap_observation(env, name)
        have = int(np.prod(env.observation_space.shape))
    if want is not None and want != have:
        raise ValueError(f"{getattr(policy, 'path', None) or 'policy'}: its actor reads "
                         f"{want} observation entries (observation {name!r}), the env gives "
                         f"{have}")
    return env
