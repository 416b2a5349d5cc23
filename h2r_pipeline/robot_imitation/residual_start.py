"""Fine-tuning any of the five algorithms from one cloned start: a residual on a frozen base.

Tier 2 of the DRL comparison (issue #28) fine-tunes TD3, SAC, DDPG, PPO and Asym-PPO from the
SAME cloned actor. SB3's SAC and PPO have no way to start from another actor's weights, so every
algorithm learns the same thing instead: a residual r(s) in [-1, 1]^n on top of the frozen
base, the executed action being a(s) = clip(a_base(s) + scale * r(s), -1, 1) (residual RL,
Silver et al. 2018; Johannink et al. 2019). ``ResidualOnBase`` is that as an env wrapper: the
learner's action space is the residual's, the base acts inside the env, and the learner reads
the observation normalised with the base's frozen Welford statistics (so the learner runs
without a normaliser of its own). ``compose_policy`` then saves base and residual as one
``policy.ResidualActor`` with the base's normaliser: the same policy format every committed
policy has, evaluated by the same code. The algorithms differ only in how they learn r.

The start is exactly the base only where r(s) = 0: each algorithm's own initial weights give a
residual near zero (a small random output, times ``scale``), and its exploration noise is
scaled by ``scale`` too.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from h2r_pipeline.robot_imitation.env_factory import normalize_with

#: the prior name of a tier-2 cell (``drl_comparison``): fine-tuned from the cloned start
START_PRIOR = "bc_start"


class ResidualOnBase(gym.Wrapper):
    """The env as a residual learner sees it: actions are residuals r in [-1, 1]^n, executed
    as clip(a_base(s) + scale * r, -1, 1) with the frozen base's action; observations are
    normalised with the base's statistics (the ones the base and the residual both read)."""

    def __init__(self, env: gym.Env, base: Any, scale: float) -> None:
        super().__init__(env)
        if scale <= 0:
            raise ValueError(f"residual scale must be positive, got {scale}")
        self.base, self.scale = base, float(scale)
        n_obs = int(np.prod(env.observation_space.shape))
        first = next((m for m in base.actor.modules() if isinstance(m, th.nn.Linear)), None)
        if first is not None and int(first.in_features) != n_obs:
            raise ValueError(f"{getattr(base, 'path', None) or 'base policy'}: its actor reads "
                             f"{first.in_features} observation entries, the env gives {n_obs}")
        shape = env.action_space.shape
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n_obs,), dtype=np.float32)
        self._x: np.ndarray | None = None

    def _normalised(self, obs: np.ndarray) -> np.ndarray:
        self._x = normalize_with(self.base.normalizer, np.asarray(obs, dtype=np.float32)[None])[0]
        return self._x

    def base_action(self) -> np.ndarray:
        """The frozen base's action on the current (normalised) observation."""
        assert self._x is not None, "reset the env first"
        with th.no_grad():
            return self.base.actor(th.as_tensor(self._x[None])).numpy()[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._normalised(obs), info

    def step(self, action: Any):
        r = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        a = np.clip(self.base_action() + self.scale * r, -1.0, 1.0).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(a)
        return self._normalised(obs), reward, terminated, truncated, info


def learner_config(config: Any) -> Any:
    """A learner's configuration for a residual on a base: no normaliser of its own (the
    wrapper hands it the base-normalised observation), no demonstrations or cloning (the
    start is the base), no TD3-internal residual."""
    changes: dict[str, Any] = {"normalize": False, "freeze_normalizer_after": None,
                               "demo_episodes": 0, "bc_updates": 0}
    if hasattr(config, "dagger_rounds"):
        changes["dagger_rounds"] = 0
    if hasattr(config, "init_policy"):
        changes.update(init_policy=None, residual_scale=0.0)
    return replace(config, **changes)


def _merged_seeds(a: dict[str, list[int]], b: dict[str, list[int]]) -> dict[str, list[int]]:
    out = {k: list(v) for k, v in a.items()}
    for k, (lo, hi) in b.items():
        out[k] = [min(lo, out[k][0]), max(hi, out[k][1])] if k in out else [int(lo), int(hi)]
    return out


def compose_policy(learned: Any, base: Any, scale: float, base_path: str | Path) -> Any:
    """One ``Policy``: the base and the learned residual as a ``ResidualActor``, the base's
    normaliser, and a record that names it by what ran (``sac (from bc)``)."""
    from h2r_pipeline.model_store import method_name, policy_training_seeds, trained_with
    from h2r_pipeline.robot_imitation.policy import Policy, ResidualActor

    if learned.normalizer is not None:
        raise ValueError("a residual learner reads the base-normalised observation; it must "
                         "have no normaliser of its own")
    actor = th.nn.Sequential(ResidualActor(base.actor, learned.actor, scale)).eval()
    meta = dict(learned.meta)
    meta["prior"] = method_name(base.meta)
    meta["init_policy"] = {"path": str(base_path), "sha256": base.sha256,
                           "algorithm": method_name(base.meta),
                           "trained_with": base.meta.get("trained_with"),
                           "trained_on": policy_training_seeds(base.meta)}
    meta["trained_on"] = _merged_seeds(policy_training_seeds(learned.meta),
                                       policy_training_seeds(base.meta))
    meta["residual_on_start"] = {"scale": float(scale), "how": "residual_start.ResidualOnBase"}
    meta["trained_with"] = f"{trained_with(meta)}, residual {scale:g} on the frozen start"
    meta["algorithm"] = method_name(meta)
    return Policy(actor, base.normalizer, meta)


def train_from_start(action: str, algorithm: str, config: Any, out_dir: str | Path, *,
                     start: str | Path, scale: float, seed: int, total_steps: int,
                     env_kwargs: dict[str, Any], progress: Any = None) -> tuple[Any, Path]:
    """Train ``algorithm``'s residual on the frozen policy ``start`` (resumable, as
    ``training.train_policy``) and save the composed policy in ``out_dir/policy_from_start``;
    returns (the training result, the composed policy's folder)."""
    from h2r_pipeline.robot_imitation.env_factory import make_env
    from h2r_pipeline.robot_imitation.policy import load_policy
    from h2r_pipeline.robot_imitation.training import train_policy

    base = load_policy(start)
    kwargs = dict(env_kwargs)

    def factory() -> gym.Env:
        return ResidualOnBase(make_env(action, **kwargs), base, scale)

    res = train_policy(action, algorithm, learner_config(config), out_dir, seed=seed,
                       total_steps=total_steps, progress=progress, env_kwargs=kwargs,
                       env_factory=factory)
    composed = compose_policy(load_policy(res.policy_path), base, scale, start)
    folder = Path(out_dir) / "policy_from_start"
    composed.save(folder)
    return res, folder
