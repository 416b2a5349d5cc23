"""Training of the robot primitives: TD3 (Sec. 3.3, Eqs. 9-11, Table 4) and the RL baselines.

Every algorithm is stable-baselines3's (TD3, SAC, DDPG, PPO; Asym-PPO is SB3's PPO with the
policy of ``asym_ppo``). This module adds what the paper's setting needs around them:

* configurations as dataclasses: ``TD3Config.paper()`` (Table 4), ``TD3Config.authors()`` (the
  authors' public code) and ``TD3Config.fast()`` (ours, for a laptop CPU), and the baselines;
* Welford observation normalisation (Eqs. 4-5) whose statistics are saved with the policy;
* learning from demonstration: scripted-planner episodes (optionally with DART action noise)
  in the replay buffer, a behaviour-cloning warm start of the actor, optional DAgger rounds,
  a critic warm-up with the actor frozen, and a TD3+BC actor loss;
* atomic checkpoints every N steps (model, normaliser, replay buffer where it fits, step count,
  training curve) from which a killed run resumes with its step count;
* a progress callback and a training curve (one row per episode) as CSV;
* ``Policy``: the deterministic actor plus its frozen normaliser, small enough to commit, with
  ``act(obs)``; ``load_policy(path)`` reads it back.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger as SB3Logger
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.utils import polyak_update, update_learning_rate
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from h2r_pipeline.robot_imitation import checkpoints
from h2r_pipeline.robot_imitation.asym_ppo import AsymmetricActorCriticPolicy, PrivilegedObservation
from h2r_pipeline.robot_imitation.normalization import WelfordNormalize
from h2r_pipeline.splits import RL_DAGGER, RL_DEMONSTRATIONS, policy_trained_on
from h2r_pipeline.storage.atomic import (  # noqa: F401  (atomic_write_bytes re-exported)
    atomic_torch_save,
    atomic_write_bytes,
    atomic_write_text,
    sha256_file,
)

ALGORITHMS: tuple[str, ...] = ("td3", "sac", "ddpg", "ppo", "asym_ppo")
ENV_ID = "h2r/UR5eSuction-v0"
POLICY_FORMAT = "h2r-policy/1"
ProgressFn = Callable[[dict[str, Any]], None]


# ---------------------------------------------------------------------------------------------
# configurations
# ---------------------------------------------------------------------------------------------
@dataclass
class CommonConfig:
    """Settings shared by every algorithm: networks, envs, normalisation, checkpoints."""

    #: configuration name recorded with the policy
    name: str = "default"
    #: hidden layer sizes of actor and critic (the paper does not state them)
    net_arch: tuple[int, ...] = (256, 256)
    #: parallel envs; "dummy" steps them in this process, "subproc" one process each
    n_envs: int = 1
    vec_env: str = "dummy"
    #: Welford normalisation (Eqs. 4-5); None normalises every entry (authors: joints 0-11)
    normalize: bool = True
    normalize_indices: tuple[int, ...] | None = None
    #: bound on normalised values (None: no clipping)
    normalize_clip: float | None = 10.0
    #: stop updating the statistics after this many steps (None: never), so that stored
    #: transitions and new ones share one normalisation
    freeze_normalizer_after: int | None = None
    #: anneal the approach weights of Table 2 with training progress (env.set_reward_progress)
    anneal_reward: bool = True
    #: steps over which the annealing runs (None: the run's total steps)
    reward_anneal_steps: int | None = None
    #: checkpoint and curve flush every this many steps (0: only at the end), and at least
    #: four times per run (``_Runner.checkpoint_every``)
    checkpoint_every: int = 10_000
    #: also checkpoint (every phase: demonstrations, behaviour cloning, TD3) when this many
    #: seconds passed since the last save; 0 ties checkpoints to the phase length alone
    checkpoint_seconds: float = 60.0
    #: keep the replay buffer in checkpoints when it is at most this many MB
    replay_buffer_checkpoint_mb: float = 300.0
    #: call ``progress`` every this many steps
    log_every: int = 1_000
    #: torch threads (the machine is shared; 1 is usually fastest for small MLPs)
    torch_threads: int = 1
    device: str = "cpu"


@dataclass
class TD3Config(CommonConfig):
    """TD3 (Fujimoto et al. 2018) as used in Sec. 3.3; defaults are Table 4 of the paper."""

    name: str = "paper"
    #: learning rates of actor and critic (Table 4: 4e-4 both)
    learning_rate_actor: float = 4e-4
    learning_rate_critic: float = 4e-4
    #: discount gamma and soft update rate rho (Table 4)
    gamma: float = 0.99
    tau: float = 0.005
    buffer_size: int = 1_000_000
    batch_size: int = 256
    #: policy delay d, exploration noise sigma, target noise sigma~, noise clip c (Table 4)
    policy_delay: int = 2
    exploration_noise: float = 0.2
    target_noise: float = 0.2
    noise_clip: float = 0.5
    #: exploration noise decays linearly to this over ``noise_decay_steps`` (0: constant)
    exploration_noise_final: float = 0.2
    noise_decay_steps: int = 0
    #: gradient updates begin after this many stored transitions ...
    learning_starts: int = 10_000
    #: ... and actions are uniform random for this many steps (None: until learning starts)
    random_steps: int | None = None
    #: env steps between updates and updates per env step
    train_freq: int = 1
    gradient_steps: int = 1
    #: scripted-planner demonstrations stored in the replay buffer before training
    demo_episodes: int = 0
    #: DART (Laskey et al. 2017): Gaussian noise of this std on the executed demonstration
    #: actions (joint entries), while the clean planner action is the BC label; the noise
    #: shows the actor how the planner recovers from small deviations
    demo_noise: float = 0.0
    #: success threshold tau_d (m) of the env in which demonstrations and DAgger rollouts run
    #: (None: the training env's). A strict one lets the planner's episodes go on into the
    #: goal, so the actor learns to stop and hold there, not only to arrive within 2 cm
    demo_tau_d: float | None = None
    #: behaviour-cloning gradient updates of the actor on the demonstrations (0: none), and
    #: after each DAgger round on all labels so far
    bc_updates: int = 0
    bc_refit_updates: int = 1_000
    bc_learning_rate: float = 1e-3
    #: DAgger rounds after BC: the actor drives, the planner labels the visited states, the
    #: actor is re-fitted on all labels (Ross et al. 2011); the transitions enter the buffer
    dagger_rounds: int = 0
    dagger_episodes: int = 50
    #: in DAgger round k the planner's own action is executed with probability
    #: dagger_beta * 0.5 ** k instead of the actor's (0: the actor alone drives)
    dagger_beta: float = 0.0
    #: updates with the actor frozen after a BC warm start (the critic learns its value first)
    critic_warmup_updates: int = 0
    #: TD3+BC (Fujimoto & Gu 2021) during RL: the actor loss becomes
    #: -alpha Q / mean|Q| + bc_weight * MSE(pi(s), a_expert) on planner-labelled states, which
    #: keeps the fine-tuned actor near the demonstrations (0: plain TD3)
    bc_weight: float = 0.0
    bc_alpha: float = 2.5

    @classmethod
    def paper(cls, **overrides: Any) -> TD3Config:
        """Table 4 of the paper."""
        return replace(cls(), **overrides)

    @classmethod
    def authors(cls, **overrides: Any) -> TD3Config:
        """The values of the authors' public code (512-512 nets, lr 1e-4, decaying noise)."""
        return replace(cls(name="authors", net_arch=(512, 512), learning_rate_actor=1e-4,
                           learning_rate_critic=1e-4, learning_starts=25_600,
                           random_steps=20_000, exploration_noise_final=0.0,
                           noise_decay_steps=500_000, normalize_indices=tuple(range(12))),
                       **overrides)

    @classmethod
    def fast(cls, **overrides: Any) -> TD3Config:
        """Ours, for a 2-core CPU: learning from demonstration, then TD3.

        500 planner episodes with DART noise (0.2), run with a strict success threshold (2 mm)
        so that they go on into the goal and show the actor how to stop and hold there, fill
        the replay buffer and train the actor by behaviour cloning (20000 updates). The critic
        then learns for 2000 updates with the actor frozen before TD3+BC updates start (at
        about step 6000). Measured here (benchmarks/rl_time_to_success.py, 100 episodes, 19
        objects): the BC actor alone meets the bar for move (95% at 2 cm) and put (91%) in
        ~11 min; demonstrations that ended at 2 cm gave 52% and 63% (reach and pick met it
        already with 250 of them and 4000 updates). DAgger rounds
        (``dagger_rounds``) did not help on top (move 87% with 1 round, put 54% with 3). In
        the TD3 phase, plain TD3 and TD3+BC with bc_weight 1 collapsed within ~1000 actor
        updates; with bc_weight 100 reach held 94% at 2 cm after 1500 actor updates (from
        100%). The ``quick`` profile stops before the TD3 phase. Those figures count a
        single step within 2 cm as success; held for the authors' 10 steps (Table 7 now), the
        committed BC actors score reach 69%, pick 0%, move 85%, put 80%
        (benchmarks/policy_success_held.py): the demonstrations end at their first step within
        2 mm, so the actor never sees a goal held.
        """
        return replace(cls(name="fast", net_arch=(256, 256), learning_rate_actor=3e-4,
                           learning_rate_critic=1e-3, buffer_size=200_000, learning_starts=2_000,
                           random_steps=0, exploration_noise=0.1, exploration_noise_final=0.05,
                           noise_decay_steps=100_000, demo_episodes=500, demo_noise=0.2,
                           demo_tau_d=0.002, bc_updates=20_000, dagger_rounds=0,
                           dagger_episodes=50, bc_refit_updates=4_000,
                           bc_weight=100.0, bc_alpha=2.5, reward_anneal_steps=100_000,
                           critic_warmup_updates=2_000, freeze_normalizer_after=0,
                           train_freq=2, gradient_steps=1, checkpoint_every=5_000),
                       **overrides)


@dataclass
class DDPGConfig(TD3Config):
    """DDPG (Lillicrap et al. 2015) baseline; defaults follow the authors' code."""

    name: str = "authors"
    learning_rate_actor: float = 1e-4
    learning_rate_critic: float = 1e-3
    tau: float = 0.001
    policy_delay: int = 1
    target_noise: float = 0.0
    noise_clip: float = 0.0


@dataclass
class SACConfig(CommonConfig):
    """SAC (Haarnoja et al. 2018) baseline; the authors fix the entropy weight alpha at 0.1."""

    name: str = "authors"
    learning_rate: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    buffer_size: int = 1_000_000
    batch_size: int = 256
    #: entropy coefficient: a float, or "auto" to tune it
    ent_coef: float | str = 0.1
    learning_starts: int = 10_000
    train_freq: int = 1
    gradient_steps: int = 1
    demo_episodes: int = 0


@dataclass
class PPOConfig(CommonConfig):
    """PPO (Schulman et al. 2017) and Asym-PPO baselines; SB3's defaults for the rest."""

    name: str = "default"
    learning_rate: float = 3e-4
    gamma: float = 0.99
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0


AnyConfig = TD3Config | SACConfig | PPOConfig


def default_config(algorithm: str, name: str = "paper") -> AnyConfig:
    """The named configuration of an algorithm ("paper", "authors", "fast"; baselines: theirs)."""
    _check_algorithm(algorithm)
    if algorithm == "td3":
        makers = {"paper": TD3Config.paper, "authors": TD3Config.authors, "fast": TD3Config.fast}
        if name not in makers:
            raise ValueError(f"unknown TD3 configuration {name!r}; expected one of "
                             f"{', '.join(makers)}")
        return makers[name]()
    if algorithm == "ddpg":
        return DDPGConfig()
    if algorithm == "sac":
        return SACConfig()
    return PPOConfig()


#: training steps per profile; "paper" is the paper's ~3.5 M steps (35,000 episodes)
PROFILE_STEPS: dict[str, dict[str, int]] = {
    "smoke": {"reach": 1_000, "pick": 1_000, "move": 1_000, "put": 1_000},
    # quick = TD3Config.fast up to its learning start: the demonstration phase (DART + BC),
    # which alone met the bar for all four; its RL fine-tuning collapsed in our runs
    "quick": {"reach": 2_000, "pick": 2_000, "move": 2_000, "put": 2_000},
    "paper": {"reach": 3_500_000, "pick": 3_500_000, "move": 3_500_000, "put": 3_500_000},
}


def profile_steps(profile: str, action: str) -> int:
    """Training steps for a run profile (smoke/quick/paper) and primitive."""
    if profile not in PROFILE_STEPS:
        raise ValueError(f"unknown profile {profile!r}; expected one of {', '.join(PROFILE_STEPS)}")
    if action not in PROFILE_STEPS[profile]:
        raise ValueError(f"unknown action {action!r}; expected one of "
                         f"{', '.join(PROFILE_STEPS[profile])}")
    return PROFILE_STEPS[profile][action]


def profile_config(profile: str, algorithm: str = "td3") -> AnyConfig:
    """The configuration a run profile trains with: ``smoke`` a tiny one for tests (small
    nets, a handful of demonstrations), ``quick`` ours (``TD3Config.fast``; the baselines their
    defaults with an early start), ``paper`` the paper's (Table 4) or the authors' values."""
    _check_algorithm(algorithm)
    if profile not in PROFILE_STEPS:
        raise ValueError(f"unknown profile {profile!r}; expected one of {', '.join(PROFILE_STEPS)}")
    if profile == "paper":
        return default_config(algorithm, "paper")
    if algorithm == "td3":
        cfg: AnyConfig = TD3Config.fast()
    else:
        cfg = default_config(algorithm)
        if isinstance(cfg, (TD3Config, SACConfig)):
            cfg = replace(cfg, learning_starts=1_000, buffer_size=200_000)
    if profile == "smoke":
        small: dict[str, Any] = {"net_arch": (32, 32), "checkpoint_every": 500}
        if isinstance(cfg, TD3Config):
            small.update(learning_starts=200, batch_size=64, buffer_size=5_000,
                         demo_episodes=min(cfg.demo_episodes, 3), bc_updates=min(cfg.bc_updates, 200),
                         critic_warmup_updates=min(cfg.critic_warmup_updates, 100),
                         dagger_rounds=min(cfg.dagger_rounds, 1),
                         dagger_episodes=min(cfg.dagger_episodes, 1),
                         bc_refit_updates=min(cfg.bc_refit_updates, 100))
        elif isinstance(cfg, SACConfig):
            small.update(learning_starts=200, batch_size=64, buffer_size=5_000)
        else:
            small.update(n_steps=256, batch_size=64, n_epochs=2)
        cfg = replace(cfg, **small)
    return cfg


def config_to_dict(config: AnyConfig) -> dict[str, Any]:
    d = asdict(config)
    d["class"] = type(config).__name__
    return d


def config_from_dict(d: dict[str, Any]) -> AnyConfig:
    classes = {c.__name__: c for c in (TD3Config, DDPGConfig, SACConfig, PPOConfig)}
    d = dict(d)
    cls = classes[d.pop("class")]
    names = {f.name for f in fields(cls)}
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names}
    return cls(**kwargs)


def _check_algorithm(algorithm: str) -> None:
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; expected one of {', '.join(ALGORITHMS)}")


# ---------------------------------------------------------------------------------------------
# environments and normalisation
# ---------------------------------------------------------------------------------------------
def make_env(action: str, seed: int | None = None, n_objects: int = 19,
             **env_kwargs: Any) -> gym.Env:
    """The paper's env for one primitive (registers it on first use)."""
    import h2r_pipeline.robot_imitation  # noqa: F401  (registers the env id)

    env = gym.make(ENV_ID, task=action, n_objects=n_objects, **env_kwargs)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


EnvFactory = Callable[[], gym.Env]


def _wrap_for_training(env: gym.Env, algorithm: str, config: AnyConfig) -> gym.Env:
    if algorithm == "asym_ppo":
        env = PrivilegedObservation(env)
    if config.normalize:
        env = WelfordNormalize(env, indices=config.normalize_indices,
                               clip=config.normalize_clip)
    return env


def merge_normalizer_states(states: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Combine Welford statistics of several envs (Chan et al.'s parallel formula)."""
    if not states:
        raise ValueError("no normaliser states to merge")
    out = dict(states[0])
    n, mean, m2 = int(out["n"]), np.asarray(out["mean"], float), np.asarray(out["m2"], float)
    for s in states[1:]:
        nb, mb, m2b = int(s["n"]), np.asarray(s["mean"], float), np.asarray(s["m2"], float)
        tot = n + nb
        if tot == 0:
            continue
        delta = mb - mean
        mean = mean + delta * nb / tot
        m2 = m2 + m2b + delta ** 2 * n * nb / tot
        n = tot
    out.update(n=n, mean=mean.tolist(), m2=m2.tolist())
    return out


def _normalizer_state(venv: VecEnv) -> dict[str, Any] | None:
    if not venv.has_attr("stats"):
        return None
    return merge_normalizer_states(venv.env_method("state_dict"))


def _set_normalizer(venv: VecEnv, state: dict[str, Any] | None, frozen: bool | None = None) -> None:
    if state is None or not venv.has_attr("stats"):
        return
    venv.env_method("load_state_dict", state)
    if frozen is not None:
        venv.set_attr("frozen", frozen)


def normalize_with(state: dict[str, Any] | None, obs: np.ndarray) -> np.ndarray:
    """Apply saved Welford statistics (frozen) to raw observations of shape (..., n)."""
    obs = np.asarray(obs, dtype=np.float64).copy()
    if state is None:
        return obs.astype(np.float32)
    idx = np.asarray(state["indices"], dtype=int)
    n = int(state["n"])
    m2 = np.asarray(state["m2"], dtype=np.float64)
    std = np.sqrt(m2 / n) if n > 0 else np.ones_like(m2)
    part = (obs[..., idx] - np.asarray(state["mean"])) / (std + float(state["epsilon"]))
    if state.get("clip") is not None:
        part = np.clip(part, -state["clip"], state["clip"])
    obs[..., idx] = part
    return obs.astype(np.float32)


def _build_vec_env(action: str, algorithm: str, config: AnyConfig, seed: int,
                   env_kwargs: dict[str, Any], env_factory: EnvFactory | None) -> VecEnv:
    def maker(i: int) -> Callable[[], gym.Env]:
        def _make() -> gym.Env:
            base = env_factory() if env_factory is not None else make_env(action, **env_kwargs)
            return _wrap_for_training(base, algorithm, config)
        return _make

    fns = [maker(i) for i in range(config.n_envs)]
    if config.vec_env == "subproc" and config.n_envs > 1:
        venv: VecEnv = SubprocVecEnv(fns, start_method="fork")
    elif config.vec_env in ("dummy", "subproc"):
        venv = DummyVecEnv(fns)
    else:
        raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {config.vec_env!r}")
    venv.seed(seed)
    venv.action_space.seed(seed)
    return venv


# ---------------------------------------------------------------------------------------------
# SB3 algorithms with the paper's options
# ---------------------------------------------------------------------------------------------
class _PaperOffPolicyMixin:
    """Separate actor/critic learning rates, random steps apart from learning starts, an actor
    frozen for ``critic_warmup_updates`` updates after a BC warm start."""

    actor_lr: float
    critic_lr: float
    random_steps: int | None
    actor_frozen_until: int = 0

    def _update_learning_rate(self, optimizers: Any) -> None:  # SB3 hook
        frozen = self._n_updates < self.actor_frozen_until  # type: ignore[attr-defined]
        update_learning_rate(self.actor.optimizer, 0.0 if frozen else self.actor_lr)  # type: ignore
        update_learning_rate(self.critic.optimizer, self.critic_lr)  # type: ignore
        self.logger.record("train/learning_rate", self.critic_lr)  # type: ignore

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1):
        steps = learning_starts if self.random_steps is None else self.random_steps
        return super()._sample_action(steps, action_noise, n_envs)  # type: ignore[misc]


class PaperTD3(_PaperOffPolicyMixin, TD3):
    """SB3's TD3 with the paper's options (see ``_PaperOffPolicyMixin``) and an optional
    behaviour-cloning term in the actor loss (TD3+BC) on expert-labelled states."""

    bc_weight: float = 0.0
    bc_alpha: float = 2.5
    bc_obs: th.Tensor | None = None
    bc_actions: th.Tensor | None = None

    def set_bc_data(self, obs: np.ndarray, actions: np.ndarray) -> None:
        self.bc_obs = th.as_tensor(obs, dtype=th.float32, device=self.device)
        self.bc_actions = th.as_tensor(actions, dtype=th.float32, device=self.device)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "bc_obs", "bc_actions"]

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if not self.bc_weight or self.bc_obs is None:
            return super().train(gradient_steps, batch_size)
        # TD3 as in SB3 (Eqs. 9-10: clipped double-Q target with target smoothing), with the
        # delayed actor step of Eq. 11 regularised towards the expert labels
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses, bc_losses = [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            with th.no_grad():
                noise = data.actions.clone().data.normal_(0, self.target_policy_noise)
                noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (self.actor_target(data.next_observations) + noise).clamp(-1, 1)
                next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
                min_next_q, _ = th.min(next_q, dim=1, keepdim=True)
                y = data.rewards + (1 - data.dones) * self.gamma * min_next_q
            critic_loss = sum(th.nn.functional.mse_loss(q, y)
                              for q in self.critic(data.observations, data.actions))
            critic_losses.append(float(critic_loss.item()))
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:
                q = self.critic.q1_forward(data.observations, self.actor(data.observations))
                lam = self.bc_alpha / q.abs().mean().detach().clamp_min(1e-6)
                idx = th.randint(0, len(self.bc_obs), (batch_size,), device=self.device)
                bc = th.nn.functional.mse_loss(self.actor(self.bc_obs[idx]), self.bc_actions[idx])
                actor_loss = -lam * q.mean() + self.bc_weight * bc
                actor_losses.append(float(actor_loss.item()))
                bc_losses.append(float(bc.item()))
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/critic_loss", float(np.mean(critic_losses)))
        if actor_losses:
            self.logger.record("train/actor_loss", float(np.mean(actor_losses)))
            self.logger.record("train/bc_loss", float(np.mean(bc_losses)))


class PaperDDPG(_PaperOffPolicyMixin, DDPG):
    """SB3's DDPG with separate actor and critic learning rates (authors: 1e-4 / 1e-3)."""


def _build_model(algorithm: str, config: AnyConfig, venv: VecEnv, seed: int) -> BaseAlgorithm:
    common = {"env": venv, "seed": seed, "device": config.device, "verbose": 0}
    net = list(config.net_arch)
    n_actions = venv.action_space.shape[0]
    if algorithm in ("td3", "ddpg"):
        assert isinstance(config, TD3Config)
        cls = PaperTD3 if algorithm == "td3" else PaperDDPG
        noise = NormalActionNoise(np.zeros(n_actions), config.exploration_noise * np.ones(n_actions))
        kwargs: dict[str, Any] = dict(
            learning_rate=config.learning_rate_critic, buffer_size=config.buffer_size,
            learning_starts=config.learning_starts, batch_size=config.batch_size,
            tau=config.tau, gamma=config.gamma, train_freq=config.train_freq,
            gradient_steps=config.gradient_steps, action_noise=noise,
            policy_kwargs={"net_arch": net})
        if algorithm == "td3":
            kwargs.update(policy_delay=config.policy_delay, target_policy_noise=config.target_noise,
                          target_noise_clip=config.noise_clip)
        model = cls("MlpPolicy", **kwargs, **common)
        model.actor_lr = config.learning_rate_actor
        model.critic_lr = config.learning_rate_critic
        model.random_steps = config.random_steps
        if algorithm == "td3":
            model.bc_weight, model.bc_alpha = config.bc_weight, config.bc_alpha
        return model
    if algorithm == "sac":
        assert isinstance(config, SACConfig)
        return SAC("MlpPolicy", learning_rate=config.learning_rate, buffer_size=config.buffer_size,
                   learning_starts=config.learning_starts, batch_size=config.batch_size,
                   tau=config.tau, gamma=config.gamma, train_freq=config.train_freq,
                   gradient_steps=config.gradient_steps, ent_coef=config.ent_coef,
                   policy_kwargs={"net_arch": net}, **common)
    assert isinstance(config, PPOConfig)
    policy: Any = AsymmetricActorCriticPolicy if algorithm == "asym_ppo" else "MlpPolicy"
    return PPO(policy, learning_rate=config.learning_rate, n_steps=config.n_steps,
               batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
               gae_lambda=config.gae_lambda, clip_range=config.clip_range,
               ent_coef=config.ent_coef, policy_kwargs={"net_arch": {"pi": net, "vf": net}},
               **common)


def _algorithm_class(algorithm: str) -> type[BaseAlgorithm]:
    return {"td3": PaperTD3, "ddpg": PaperDDPG, "sac": SAC, "ppo": PPO, "asym_ppo": PPO}[algorithm]


def _restore_paper_options(model: BaseAlgorithm, algorithm: str, config: AnyConfig) -> None:
    if algorithm in ("td3", "ddpg"):
        assert isinstance(config, TD3Config)
        model.actor_lr = config.learning_rate_actor  # type: ignore[attr-defined]
        model.critic_lr = config.learning_rate_critic  # type: ignore[attr-defined]
        model.random_steps = config.random_steps  # type: ignore[attr-defined]
        if algorithm == "td3":
            model.bc_weight, model.bc_alpha = config.bc_weight, config.bc_alpha  # type: ignore


# ---------------------------------------------------------------------------------------------
# the exported policy: deterministic actor + frozen normaliser
# ---------------------------------------------------------------------------------------------
def _layer_spec(module: th.nn.Module) -> list[list[Any]]:
    """Flatten a Sequential of Linear/ReLU/Tanh/Hardtanh into a plain list (for JSON)."""
    spec: list[list[Any]] = []
    for m in module.modules():
        if isinstance(m, th.nn.Sequential):
            continue
        if isinstance(m, th.nn.Linear):
            spec.append(["linear", m.in_features, m.out_features])
        elif isinstance(m, th.nn.ReLU):
            spec.append(["relu"])
        elif isinstance(m, th.nn.Tanh):
            spec.append(["tanh"])
        elif isinstance(m, th.nn.Hardtanh):
            spec.append(["hardtanh"])
        elif isinstance(m, th.nn.Flatten) or not list(m.children()):
            raise ValueError(f"cannot export actor layer {type(m).__name__}")
    return spec


def _build_from_spec(spec: Sequence[Sequence[Any]]) -> th.nn.Sequential:
    layers: list[th.nn.Module] = []
    for item in spec:
        kind = item[0]
        if kind == "linear":
            layers.append(th.nn.Linear(int(item[1]), int(item[2])))
        elif kind == "relu":
            layers.append(th.nn.ReLU())
        elif kind == "tanh":
            layers.append(th.nn.Tanh())
        elif kind == "hardtanh":
            layers.append(th.nn.Hardtanh(-1.0, 1.0))
        else:
            raise ValueError(f"unknown layer kind {kind!r} in policy spec")
    return th.nn.Sequential(*layers)


def deterministic_actor(model: BaseAlgorithm, algorithm: str) -> th.nn.Sequential:
    """The deterministic action map obs -> action in [-1, 1] of a trained SB3 model."""
    import copy

    pol = model.policy
    if algorithm in ("td3", "ddpg"):
        seq = copy.deepcopy(pol.actor.mu)
    elif algorithm == "sac":
        seq = th.nn.Sequential(copy.deepcopy(pol.actor.latent_pi), copy.deepcopy(pol.actor.mu),
                               th.nn.Tanh())
    else:
        seq = th.nn.Sequential(copy.deepcopy(pol.mlp_extractor.policy_net),
                               copy.deepcopy(pol.action_net), th.nn.Hardtanh(-1.0, 1.0))
    flat = _build_from_spec(_layer_spec(seq))
    flat.load_state_dict({k: v for k, v in zip(flat.state_dict(), seq.state_dict().values(),
                                                   strict=True)})
    return flat.cpu().eval()


@dataclass
class Policy:
    """A trained primitive: ``act(obs)`` maps a raw env observation to an action (deterministic).

    ``normalizer`` holds frozen Welford statistics (``WelfordNormalize.state_dict()``); the
    actor sees normalised observations as in training.
    """

    actor: th.nn.Sequential
    normalizer: dict[str, Any] | None
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        x = normalize_with(self.normalizer, x[None] if single else x)
        with th.no_grad():
            a = self.actor(th.as_tensor(x)).numpy()
        return a[0] if single else a

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)

    @property
    def algorithm(self) -> str:
        return str(self.meta.get("algorithm", "unknown"))

    @property
    def action(self) -> str:
        return str(self.meta.get("action", "unknown"))

    @property
    def sha256(self) -> str:
        """Hash of the weights and normaliser (the checkpoint hash of the evaluation table)."""
        h = hashlib.sha256()
        for k, v in self.actor.state_dict().items():
            h.update(k.encode())
            h.update(v.detach().cpu().numpy().tobytes())
        h.update(json.dumps(self.normalizer, sort_keys=True).encode())
        return h.hexdigest()

    def save(self, directory: str | Path) -> Path:
        """Write ``actor.pt`` and ``policy.json`` atomically into ``directory``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        atomic_torch_save({"spec": _layer_spec(self.actor), "state_dict": self.actor.state_dict()},
                           d / "actor.pt")
        doc = {"format": POLICY_FORMAT, **self.meta, "normalizer": self.normalizer,
               "sha256": self.sha256}
        atomic_write_text(d / "policy.json", json.dumps(doc, indent=2, default=_json_default))
        self.path = d
        return d


def load_policy(path: str | Path) -> Policy:
    """Load a policy saved by ``Policy.save`` (a folder, its ``policy.json``, or a training dir)."""
    p = Path(path)
    if p.is_file() and p.name == "policy.json":
        p = p.parent
    if (p / "policy" / "policy.json").exists():
        p = p / "policy"
    meta_path, actor_path = p / "policy.json", p / "actor.pt"
    if not meta_path.exists() or not actor_path.exists():
        raise FileNotFoundError(f"{p}: not a policy folder (needs policy.json and actor.pt)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{meta_path}: invalid JSON ({e})") from e
    if meta.get("format") != POLICY_FORMAT:
        raise ValueError(f"{meta_path}: format {meta.get('format')!r}, expected {POLICY_FORMAT!r}")
    try:
        blob = th.load(actor_path, map_location="cpu", weights_only=True)
        actor = _build_from_spec(blob["spec"])
        actor.load_state_dict(blob["state_dict"])
    except Exception as e:  # corrupt or foreign file
        raise ValueError(f"{actor_path}: cannot load actor weights ({e})") from e
    normalizer = meta.pop("normalizer", None)
    meta.pop("format", None)
    saved_hash = meta.pop("sha256", None)
    policy = Policy(actor.eval(), normalizer, meta, p)
    if saved_hash is not None and saved_hash != policy.sha256:
        raise ValueError(f"{p}: weights do not match the sha256 in policy.json")
    return policy


def export_policy(model: BaseAlgorithm, algorithm: str, normalizer: dict[str, Any] | None,
                  meta: dict[str, Any]) -> Policy:
    """The deterministic actor of ``model`` with its normaliser, as a ``Policy``."""
    if normalizer is not None and algorithm == "asym_ppo":
        normalizer = _public_half(normalizer, model.observation_space.shape[0] // 2)
    return Policy(deterministic_actor(model, algorithm), normalizer, {**meta, "algorithm": algorithm})


def _public_half(state: dict[str, Any], size: int) -> dict[str, Any]:
    """Restrict Asym-PPO's normaliser to the actor's (noisy, public) half."""
    idx = np.asarray(state["indices"])
    keep = idx < size
    return {**state, "indices": idx[keep].tolist(),
            "mean": np.asarray(state["mean"])[keep].tolist(),
            "m2": np.asarray(state["m2"])[keep].tolist()}


# ---------------------------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------------------------
def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


CURVE_COLUMNS = ("episode", "steps", "seconds", "return", "discounted_return", "length",
                 "is_success", "final_distance", "termination_reason")


def _write_curve(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CURVE_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_text(path, buf.getvalue())


def read_curve(path: str | Path) -> list[dict[str, Any]]:
    """The training curve CSV as a list of rows (numbers parsed)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.append({
                "episode": int(r["episode"]), "steps": int(r["steps"]),
                "seconds": float(r["seconds"]), "return": float(r["return"]),
                "discounted_return": float(r["discounted_return"]), "length": int(r["length"]),
                "is_success": r["is_success"] == "True",
                "final_distance": float(r["final_distance"]) if r["final_distance"] else math.nan,
                "termination_reason": r["termination_reason"]})
    return rows


# ---------------------------------------------------------------------------------------------
# checkpoints
# ---------------------------------------------------------------------------------------------
@dataclass
class TrainState:
    """What a resumed run needs besides the SB3 model: counts, clock and curve."""

    steps: int = 0
    episodes: int = 0
    seconds: float = 0.0
    #: CPU seconds of this process (the machine is shared: wall-clock alone misleads)
    cpu_seconds: float = 0.0
    demo_transitions: int = 0
    bc_done: bool = False
    #: TD3/DDPG: actor updates stay off until this many gradient updates (critic warm-up)
    actor_frozen_until: int = 0


def _checkpoint_root(out_dir: Path) -> Path:
    return out_dir / "checkpoints"


def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The folder of the newest complete checkpoint under ``out_dir``, or None."""
    pointer = _checkpoint_root(Path(out_dir)) / "latest.json"
    if not pointer.exists():
        return None
    name = json.loads(pointer.read_text())["checkpoint"]
    path = _checkpoint_root(Path(out_dir)) / name
    return path if (path / "state.json").exists() else None


def _save_checkpoint(out_dir: Path, model: BaseAlgorithm, venv: VecEnv, state: TrainState,
                     curve: list[dict[str, Any]], config: AnyConfig, keep: int = 2) -> Path:
    """Write a complete checkpoint folder atomically, then point ``latest.json`` at it."""
    root = _checkpoint_root(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{state.steps:010d}"
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{name}."))
    try:
        model.save(tmp / "model.zip")
        if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
            mb = model.replay_buffer.observations.nbytes * 2 / 2 ** 20
            if mb <= config.replay_buffer_checkpoint_mb:
                model.save_replay_buffer(tmp / "replay_buffer.pkl")
        (tmp / "normalizer.json").write_text(json.dumps(_normalizer_state(venv)))
        if getattr(model, "bc_obs", None) is not None:
            np.savez_compressed(tmp / "bc_data.npz", obs=model.bc_obs.cpu().numpy(),
                                actions=model.bc_actions.cpu().numpy())
        _write_curve(tmp / "curve.csv", curve)
        (tmp / "state.json").write_text(json.dumps(asdict(state)))
        final = root / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_text(root / "latest.json", json.dumps({"checkpoint": name, "steps": state.steps}))
    old = sorted(d for d in root.glob("step_*") if d.is_dir() and d.name != name)
    for d in old[:max(0, len(old) - (keep - 1))]:
        shutil.rmtree(d, ignore_errors=True)
    return final


# ---------------------------------------------------------------------------------------------
# the training loop glue
# ---------------------------------------------------------------------------------------------
class _TrainingCallback(BaseCallback):
    """Episode bookkeeping, progress reports, noise decay, reward annealing, checkpoints."""

    def __init__(self, runner: _Runner) -> None:
        super().__init__()
        self.r = runner
        n = runner.config.n_envs
        self.ep_return = np.zeros(n)
        self.ep_disc = np.zeros(n)
        self.ep_len = np.zeros(n, dtype=int)
        self.last_log = runner.state.steps
        self.last_ckpt = runner.state.steps
        self.checkpoint_due = False
        self.stop_pending = False

    def _on_step(self) -> bool:
        r = self.r
        steps = int(self.model.num_timesteps)
        rewards = np.asarray(self.locals["rewards"], dtype=float).reshape(-1)
        dones = np.asarray(self.locals["dones"]).reshape(-1)
        infos = self.locals["infos"]
        gamma = getattr(self.model, "gamma", 0.99)
        self.ep_disc += (gamma ** self.ep_len) * rewards
        self.ep_return += rewards
        self.ep_len += 1
        for i in np.flatnonzero(dones):
            info = infos[i]
            r.state.episodes += 1
            r.curve.append({
                "episode": r.state.episodes, "steps": steps, "seconds": round(r.seconds(), 3),
                "return": float(self.ep_return[i]), "discounted_return": float(self.ep_disc[i]),
                "length": int(self.ep_len[i]), "is_success": bool(info.get("is_success", False)),
                "final_distance": float(info.get("final_distance", math.nan)),
                "termination_reason": info.get("termination_reason")})
            self.ep_return[i] = self.ep_disc[i] = 0.0
            self.ep_len[i] = 0
        r.state.steps = steps
        r.update_schedules(steps)
        if steps - self.last_log >= r.config.log_every:
            self.last_log = steps
            r.report()
        every = r.checkpoint_every()
        if every and (steps // every > self.last_ckpt // every or r.phases.clock_due()):
            self.last_ckpt = steps
            self.checkpoint_due = True
        if self.stop_pending:
            return False
        # a requested stop takes effect one step later, after the rollout end has checkpointed
        self.stop_pending = r.stop_at is not None and steps >= r.stop_at
        return True

    def _on_rollout_end(self) -> None:
        # SB3 stores the step's transition after on_step: checkpoint once it is in the buffer
        if self.checkpoint_due:
            self.checkpoint_due = False
            self.r.checkpoint()


@dataclass
class TrainResult:
    """Where a training run left its outputs, and how long it took."""

    action: str
    algorithm: str
    policy_path: Path
    checkpoint_dir: Path | None
    curve_path: Path
    steps: int
    episodes: int
    seconds: float
    resumed_from_steps: int | None
    config: dict[str, Any]


class _Runner:
    """One training run: builds env and model (or resumes them), learns, checkpoints."""

    def __init__(self, action: str, algorithm: str, config: AnyConfig, out_dir: Path, seed: int,
                 total_steps: int, progress: ProgressFn | None, env_kwargs: dict[str, Any],
                 env_factory: EnvFactory | None, stop_at: int | None) -> None:
        self.action, self.algorithm, self.config = action, algorithm, config
        self.out_dir, self.seed, self.total_steps = out_dir, seed, total_steps
        self.progress, self.stop_at = progress, stop_at
        self.env_kwargs, self.env_factory = env_kwargs, env_factory
        self.state = TrainState()
        self.curve: list[dict[str, Any]] = []
        self._t0 = time.perf_counter()
        self._seconds0 = 0.0
        self._cpu0, self._cpu_start = 0.0, time.process_time()
        self.resumed_from: int | None = None
        self._normalizer_frozen = False
        #: mid-phase checkpoints of demonstrations and behaviour cloning
        self.phases = checkpoints.PhaseStore(out_dir, every_s=config.checkpoint_seconds)

    def seconds(self) -> float:
        return self._seconds0 + time.perf_counter() - self._t0

    def cpu_seconds(self) -> float:
        return self._cpu0 + time.process_time() - self._cpu_start

    def setup(self, resume: bool) -> None:
        th.set_num_threads(max(1, self.config.torch_threads))
        self.venv = _build_vec_env(self.action, self.algorithm, self.config, self.seed,
                                   self.env_kwargs, self.env_factory)
        ckpt = latest_checkpoint(self.out_dir) if resume else None
        if ckpt is None:
            self.model = _build_model(self.algorithm, self.config, self.venv, self.seed)
            return
        cls = _algorithm_class(self.algorithm)
        self.model = cls.load(ckpt / "model.zip", env=self.venv, device=self.config.device)
        _restore_paper_options(self.model, self.algorithm, self.config)
        if (ckpt / "replay_buffer.pkl").exists() and isinstance(self.model, OffPolicyAlgorithm):
            self.model.load_replay_buffer(ckpt / "replay_buffer.pkl")
        norm = json.loads((ckpt / "normalizer.json").read_text())
        self.state = TrainState(**json.loads((ckpt / "state.json").read_text()))
        if (ckpt / "bc_data.npz").exists() and isinstance(self.model, PaperTD3):
            with np.load(ckpt / "bc_data.npz") as bc:
                self.model.set_bc_data(bc["obs"], bc["actions"])
        if self.state.actor_frozen_until:
            self.model.actor_frozen_until = self.state.actor_frozen_until  # type: ignore
        frozen = (self.config.freeze_normalizer_after is not None
                  and self.state.steps >= self.config.freeze_normalizer_after)
        _set_normalizer(self.venv, norm, frozen)
        self._normalizer_frozen = frozen
        self.curve = read_curve(ckpt / "curve.csv")
        self._seconds0 = self.state.seconds
        self._t0 = time.perf_counter()
        self._cpu0, self._cpu_start = self.state.cpu_seconds, time.process_time()
        self.resumed_from = self.state.steps
        # the last episode of the killed run was cut off: a resumed run starts fresh episodes
        self.model._last_obs = None  # type: ignore[attr-defined]

    # -- schedules and reports --------------------------------------------------------------
    def update_schedules(self, steps: int) -> None:
        cfg = self.config
        if isinstance(cfg, TD3Config) and cfg.noise_decay_steps > 0:
            frac = min(1.0, steps / cfg.noise_decay_steps)
            sigma = cfg.exploration_noise + frac * (cfg.exploration_noise_final
                                                    - cfg.exploration_noise)
            noise = getattr(self.model, "action_noise", None)
            if noise is not None:
                noise._sigma = sigma * np.ones_like(noise._mu)
        if (cfg.freeze_normalizer_after is not None and not self._normalizer_frozen
                and steps >= cfg.freeze_normalizer_after):
            self.freeze_normalizer()
        if cfg.anneal_reward and (steps % 1000 < cfg.n_envs or steps >= self.total_steps):
            if self.venv.has_attr("set_reward_progress"):
                horizon = cfg.reward_anneal_steps or self.total_steps
                self.venv.env_method("set_reward_progress", steps / max(1, horizon))

    def freeze_normalizer(self) -> None:
        _set_normalizer(self.venv, _normalizer_state(self.venv), frozen=True)
        self._normalizer_frozen = True

    def report(self) -> None:
        if self.progress is None:
            return
        recent = self.curve[-20:]
        self.progress({
            "steps": self.state.steps, "episodes": self.state.episodes,
            "mean_return": float(np.mean([r["return"] for r in recent])) if recent else math.nan,
            "success_rate": float(np.mean([r["is_success"] for r in recent])) if recent else math.nan,
            "seconds": round(self.seconds(), 2), "cpu_seconds": round(self.cpu_seconds(), 2)})

    def checkpoint_every(self) -> int:
        """TD3-phase steps between checkpoints: the config's, but at least four per run (a
        short run would otherwise checkpoint only at its end); 0 keeps "only at the end"."""
        every = self.config.checkpoint_every
        return min(every, checkpoints.phase_cadence(self.total_steps, saves=4)) if every else 0

    def checkpoint(self) -> Path:
        self.phases.mark_saved()  # the clock cadence counts from any save
        self.state.seconds = self.seconds()
        self.state.cpu_seconds = self.cpu_seconds()
        return _save_checkpoint(self.out_dir, self.model, self.venv, self.state, self.curve,
                                self.config)

    # -- demonstrations ---------------------------------------------------------------------
    def seed_with_demonstrations(self) -> None:
        cfg = self.config
        n_demo = getattr(cfg, "demo_episodes", 0)
        if not n_demo or self.resumed_from is not None:
            return
        if not isinstance(self.model, OffPolicyAlgorithm):
            raise ValueError("demonstrations seed a replay buffer: only for TD3, DDPG and SAC")
        noise = getattr(cfg, "demo_noise", 0.0)
        demo_tau = getattr(cfg, "demo_tau_d", None)
        from h2r_pipeline.robot_imitation.planner import holding_env_kwargs

        demo_kwargs = holding_env_kwargs(self.env_kwargs)  # demonstrations hold the goal
        if demo_tau is not None:
            demo_kwargs["tau_d"] = demo_tau
        demos = self._demonstrations(n_demo, noise, demo_kwargs)
        norm = self._warm_normalizer(demos)
        obs = normalize_with(norm, np.concatenate([d["obs"] for d in demos]))
        nxt = normalize_with(norm, np.concatenate([d["next_obs"] for d in demos]))
        executed = np.concatenate([d["action"] for d in demos]).astype(np.float32)
        act = np.concatenate([d.get("label", d["action"]) for d in demos]).astype(np.float32)
        rew = np.concatenate([d["reward"] for d in demos]).astype(np.float32)
        term = np.concatenate([d["terminated"] for d in demos]).astype(bool)
        trunc = np.concatenate([d["truncated"] for d in demos]).astype(bool)
        if noise > 0:
            self.report_stage("demonstrations", _merge_rollouts(demos))
        add_transitions(self.model, obs, nxt, executed, rew, term, trunc)
        self.state.demo_transitions = len(obs)
        if isinstance(cfg, TD3Config) and cfg.bc_updates > 0:
            behaviour_clone(self.model, obs, act, cfg.bc_updates, cfg.bc_learning_rate, self.seed,
                            progress=checkpoints.BCProgress(self.phases, cfg.bc_updates))
            for k in range(cfg.dagger_rounds):
                batch = planner_rollouts(self.model, norm, self.action, cfg.dagger_episodes,
                                         RL_DAGGER.start + self.seed + k * cfg.dagger_episodes,
                                         demo_kwargs, self.env_factory,
                                         noise_seed=self.seed + 1 + k,
                                         beta=cfg.dagger_beta * 0.5 ** k)
                b_obs = normalize_with(norm, batch["obs"])
                add_transitions(self.model, b_obs, normalize_with(norm, batch["next_obs"]),
                                batch["action"], batch["reward"], batch["terminated"],
                                batch["truncated"])
                self.state.demo_transitions += len(b_obs)
                obs = np.concatenate([obs, b_obs])
                act = np.concatenate([act, batch["label"]])
                behaviour_clone(self.model, obs, act, cfg.bc_refit_updates,
                                cfg.bc_learning_rate, self.seed + k + 1)
                self.report_stage(f"dagger round {k + 1}", batch)
            if cfg.bc_weight and isinstance(self.model, PaperTD3):
                self.model.set_bc_data(obs, act)
            if cfg.critic_warmup_updates:
                self.state.actor_frozen_until = cfg.critic_warmup_updates
                self.model.actor_frozen_until = cfg.critic_warmup_updates  # type: ignore
        if cfg.freeze_normalizer_after == 0:
            self.freeze_normalizer()
        self.state.bc_done = True

    def _demonstrations(self, n_demo: int, noise: float,
                        demo_kwargs: dict[str, Any]) -> list[dict[str, np.ndarray]]:
        """The planner's demonstrations, collected in resumable chunks (``checkpoints``)."""
        def collect(first: int, n: int, rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
            if noise > 0:
                return [planner_rollouts(None, None, self.action, n, RL_DEMONSTRATIONS.start + self.seed + first,
                                         demo_kwargs, self.env_factory, noise=noise, rng=rng)]
            return collect_planner_demonstrations(self.action, n, RL_DEMONSTRATIONS.start + self.seed + first,
                                                  demo_kwargs, self.env_factory)

        return checkpoints.resumable_demonstrations(self.phases, n_demo, self.seed, collect)

    def report_stage(self, stage: str, batch: dict[str, Any]) -> None:
        if self.progress is not None:
            self.progress({"steps": self.state.steps, "episodes": self.state.episodes,
                           "mean_return": float(np.mean(batch["returns"])),
                           "success_rate": float(np.mean(batch["successes"])),
                           "seconds": round(self.seconds(), 2),
                           "cpu_seconds": round(self.cpu_seconds(), 2), "stage": stage})

    def _warm_normalizer(self, demos: list[dict[str, np.ndarray]]) -> dict[str, Any] | None:
        """Fill the Welford statistics with the demonstration observations."""
        state = _normalizer_state(self.venv)
        if state is None:
            return None
        from h2r_pipeline.robot_imitation.normalization import RunningMeanVar

        idx = np.asarray(state["indices"], dtype=int)
        rmv = RunningMeanVar(len(idx))
        for d in demos:
            for o in d["obs"]:
                rmv.update(np.asarray(o)[idx])
        merged = merge_normalizer_states([state, {**state, "n": rmv.n, "mean": rmv.mean.tolist(),
                                                  "m2": rmv.m2.tolist()}])
        _set_normalizer(self.venv, merged)
        return merged

    # -- run ----------------------------------------------------------------------------------
    def learn(self) -> None:
        remaining = self.total_steps - self.state.steps
        if remaining > 0:
            cb = _TrainingCallback(self)
            # progress goes through ``progress`` and the curve; without a logger of its own SB3
            # creates an empty /tmp/SB3-<date> folder on every learn()
            self.model.set_logger(SB3Logger(folder=None, output_formats=[]))
            self.model.learn(remaining, callback=cb, reset_num_timesteps=self.resumed_from is None,
                             log_interval=10 ** 9)
        self.state.steps = int(self.model.num_timesteps)

    def finish(self) -> TrainResult:
        ckpt = self.checkpoint() if self.config.checkpoint_every else None
        norm = _normalizer_state(self.venv)
        meta = {"action": self.action, "config": config_to_dict(self.config), "seed": self.seed,
                "steps": self.state.steps, "episodes": self.state.episodes,
                "seconds": round(self.seconds(), 2), "cpu_seconds": round(self.cpu_seconds(), 2),
                "env_kwargs": self.env_kwargs,
                "demo_transitions": self.state.demo_transitions,
                "rl_updates": int(getattr(self.model, "_n_updates", 0)),
                "trained_on": policy_trained_on(config_to_dict(self.config), self.seed)}
        meta["trained_with"] = trained_with({**meta, "algorithm": self.algorithm})
        policy = export_policy(self.model, self.algorithm, norm, meta)
        policy.save(self.out_dir / "policy")
        curve_path = self.out_dir / "curve.csv"
        _write_curve(curve_path, self.curve)
        self.venv.close()
        self.phases.clear()  # the step checkpoint and the policy now hold everything
        return TrainResult(self.action, self.algorithm, self.out_dir / "policy", ckpt, curve_path,
                           self.state.steps, self.state.episodes, self.seconds(),
                           self.resumed_from, config_to_dict(self.config))


def train_policy(action: str, algorithm: str = "td3", config: AnyConfig | None = None,
                 out_dir: str | Path = "policy_run", seed: int = 0, total_steps: int = 10_000,
                 progress: ProgressFn | None = None, *, env_kwargs: dict[str, Any] | None = None,
                 env_factory: EnvFactory | None = None, resume: bool = True,
                 stop_after_steps: int | None = None) -> TrainResult:
    """Train one primitive with one algorithm; resume from ``out_dir``'s latest checkpoint.

    ``progress`` receives ``dict(steps, episodes, mean_return, success_rate, seconds)`` every
    ``config.log_every`` steps. ``env_factory`` replaces the paper's env (tests use small envs).
    ``stop_after_steps`` ends the run early (as if killed after the last checkpoint) without
    exporting a policy. Returns where the policy, checkpoints and curve were written.
    """
    _check_algorithm(algorithm)
    config = config or default_config(algorithm)
    if algorithm in ("td3", "ddpg") and not isinstance(config, TD3Config):
        raise ValueError(f"{algorithm} needs a TD3Config/DDPGConfig, got {type(config).__name__}")
    if algorithm == "sac" and not isinstance(config, SACConfig):
        raise ValueError(f"sac needs a SACConfig, got {type(config).__name__}")
    if algorithm in ("ppo", "asym_ppo") and not isinstance(config, PPOConfig):
        raise ValueError(f"{algorithm} needs a PPOConfig, got {type(config).__name__}")
    if total_steps <= 0:
        raise ValueError(f"total_steps must be positive, got {total_steps}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runner = _Runner(action, algorithm, config, out, seed, total_steps, progress,
                     dict(env_kwargs or {}), env_factory, stop_after_steps)
    runner.setup(resume)
    runner.seed_with_demonstrations()
    runner.learn()
    if stop_after_steps is not None and runner.state.steps < total_steps:
        runner.venv.close()
        ckpt = latest_checkpoint(out)
        steps = json.loads((ckpt / "state.json").read_text())["steps"] if ckpt else 0
        return TrainResult(action, algorithm, out / "policy", ckpt,
                           out / "curve.csv", steps, runner.state.episodes,
                           runner.seconds(), runner.resumed_from, config_to_dict(config))
    return runner.finish()


# ---------------------------------------------------------------------------------------------
# learning from demonstration
# ---------------------------------------------------------------------------------------------
def collect_planner_demonstrations(action: str, n_episodes: int, seed: int,
                                   env_kwargs: dict[str, Any] | None = None,
                                   env_factory: EnvFactory | None = None
                                   ) -> list[dict[str, np.ndarray]]:
    """Episodes of the scripted planner (``planner.collect_demonstrations``), raw observations.

    Each episode is a dict of arrays obs, action, reward, next_obs, terminated, truncated.
    """
    from h2r_pipeline.robot_imitation import planner

    env = env_factory() if env_factory is not None else make_env(action, **(env_kwargs or {}))
    try:
        episodes = planner.collect_demonstrations(env, n_episodes, seed)
    finally:
        env.close()
    out = []
    for ep in episodes:
        n = len(ep["action"])
        if n == 0:
            continue
        done = np.asarray(ep.get("done", np.zeros(n, bool)), dtype=bool).reshape(n)
        term = np.asarray(ep.get("terminated", done), dtype=bool).reshape(n)
        trunc = np.asarray(ep.get("truncated", done & ~term), dtype=bool).reshape(n)
        out.append({"obs": np.asarray(ep["obs"], np.float32).reshape(n, -1),
                    "next_obs": np.asarray(ep["next_obs"], np.float32).reshape(n, -1),
                    "action": np.clip(np.asarray(ep["action"], np.float32).reshape(n, -1), -1, 1),
                    "reward": np.asarray(ep["reward"], np.float32).reshape(n),
                    "terminated": term, "truncated": trunc})
    if not out:
        raise RuntimeError(f"the planner produced no transitions for {action!r}")
    return out


def planner_rollouts(model: BaseAlgorithm | None, normalizer: dict[str, Any] | None,
                     action: str, n_episodes: int, seed: int,
                     env_kwargs: dict[str, Any] | None = None,
                     env_factory: EnvFactory | None = None, noise: float = 0.0,
                     noise_seed: int = 0, beta: float = 0.0,
                     rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
    """Episodes in which every visited state is labelled with the scripted planner's action.

    With ``model`` (DAgger, Ross et al. 2011) its deterministic actor drives, except that the
    planner's action is executed with probability ``beta`` at each step; without it the
    planner drives, its joint entries perturbed by Gaussian ``noise`` (DART). Returns raw
    obs/next_obs, the executed actions, rewards, terminated/truncated flags, the planner
    labels, and per-episode returns and successes.
    """
    from h2r_pipeline.robot_imitation.planner import ScriptedPlanner

    env = env_factory() if env_factory is not None else make_env(action, **(env_kwargs or {}))
    actor = model.policy.actor if model is not None else None  # type: ignore[attr-defined]
    # a caller collecting in resumable chunks passes one generator through all of them
    rng = rng if rng is not None else np.random.default_rng(noise_seed)
    keys = ("obs", "next_obs", "action", "reward", "terminated", "truncated", "label")
    out: dict[str, list] = {k: [] for k in keys}
    returns, successes = [], []
    try:
        for i in range(n_episodes):
            obs, _ = env.reset(seed=seed + i)
            planner = ScriptedPlanner(env)
            total = 0.0
            while True:
                label = planner.act()
                if actor is not None and not (beta > 0 and rng.random() < beta):
                    x = th.as_tensor(normalize_with(normalizer, obs[None]), device=model.device)
                    with th.no_grad():
                        a = actor(x).cpu().numpy()[0]
                else:
                    a = np.asarray(label, dtype=np.float32).copy()
                    if noise > 0:
                        a[:6] = np.clip(a[:6] + rng.normal(0.0, noise, 6), -1.0, 1.0)
                nxt, r, term, trunc, info = env.step(a)
                for k, v in zip(keys, (obs, nxt, a, r, term, trunc, label), strict=True):
                    out[k].append(v)
                total += float(r)
                obs = nxt
                if term or trunc:
                    break
            returns.append(total)
            successes.append(bool(info.get("is_success", False)))
    finally:
        env.close()
    batch = {k: np.asarray(v) for k, v in out.items()}
    batch["label"] = np.clip(batch["label"], -1, 1).astype(np.float32)
    batch["action"] = batch["action"].astype(np.float32)
    batch["returns"], batch["successes"] = np.asarray(returns), np.asarray(successes)
    return batch


def _merge_rollouts(batches: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Chunks of ``planner_rollouts`` as one batch."""
    return {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}


def add_transitions(model: OffPolicyAlgorithm, obs: np.ndarray, next_obs: np.ndarray,
                    actions: np.ndarray, rewards: np.ndarray, terminated: np.ndarray,
                    truncated: np.ndarray) -> int:
    """Store transitions in the replay buffer (in groups of n_envs, as SB3 expects)."""
    buf = model.replay_buffer
    assert buf is not None
    n_envs = buf.n_envs
    count = (len(obs) // n_envs) * n_envs
    for i in range(0, count, n_envs):
        sl = slice(i, i + n_envs)
        infos = [{"TimeLimit.truncated": bool(t)} for t in truncated[sl]]
        buf.add(obs[sl], next_obs[sl], actions[sl], rewards[sl],
                (terminated[sl] | truncated[sl]).astype(np.float32), infos)
    return count


def behaviour_clone(model: BaseAlgorithm, obs: np.ndarray, actions: np.ndarray, updates: int,
                    lr: float, seed: int, batch_size: int = 256,
                    progress: checkpoints.BCProgress | None = None) -> float:
    """Fit the actor (and its target) to demonstration actions by MSE with ``updates`` Adam
    steps on random minibatches; returns the last loss. With ``progress`` the loop resumes
    from, and saves to, its mid-phase checkpoint."""
    actor = model.policy.actor  # type: ignore[attr-defined]
    gen = th.Generator().manual_seed(seed)
    x = th.as_tensor(obs, dtype=th.float32, device=model.device)
    y = th.as_tensor(actions, dtype=th.float32, device=model.device)
    opt = th.optim.Adam(actor.parameters(), lr=lr)
    loss = th.tensor(0.0)
    start = progress.restore(actor, opt, gen) if progress is not None else 0
    for done in range(start + 1, updates + 1):
        b = th.randint(0, len(x), (min(batch_size, len(x)),), generator=gen)
        loss = th.nn.functional.mse_loss(actor(x[b]), y[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if progress is not None:
            progress.after_update(done, actor, opt, gen)
    model.policy.actor_target.load_state_dict(actor.state_dict())  # type: ignore[attr-defined]
    return float(loss.item())


# ---------------------------------------------------------------------------------------------
# committed policies (data/policies/<action>/ with a manifest)
# ---------------------------------------------------------------------------------------------
def committed_policy_dir(action: str, algorithm: str = "td3",
                         root: str | Path | None = None) -> Path | None:
    """The committed policy folder for a primitive (``<policies>/<action>``, TD3; baselines in
    ``<policies>/<algorithm>/<action>``), or None when none is committed."""
    from h2r_pipeline.settings import DataPaths

    base = Path(root) if root is not None else DataPaths.default().policies
    d = base / action if algorithm == "td3" else base / algorithm / action
    return d if (d / "policy.json").exists() and (d / "actor.pt").exists() else None


def write_manifest(policy_dir: str | Path, *, command: str, evaluation: Any,
                   extra: dict[str, Any] | None = None) -> Path:
    """Write ``manifest.json`` beside a committed policy: the command that made it, its seed,
    steps, wall-clock and CPU time, and the evaluation table (a DataFrame or list of rows)."""
    d = Path(policy_dir)
    meta = json.loads((d / "policy.json").read_text())
    rows = evaluation.to_dict("records") if hasattr(evaluation, "to_dict") else list(evaluation)
    doc = {"command": command, "action": meta.get("action"), "algorithm": meta.get("algorithm"),
           "config": meta.get("config", {}).get("name"), "seed": meta.get("seed"),
           "steps": meta.get("steps"), "episodes": meta.get("episodes"),
           "wall_clock_s": meta.get("seconds"), "cpu_s": meta.get("cpu_seconds"),
           "sha256": meta.get("sha256"), "actor_bytes": (d / "actor.pt").stat().st_size,
           "evaluation": rows, **(extra or {})}
    out = d / "manifest.json"
    atomic_write_text(out, json.dumps(doc, indent=2, default=_json_default))
    return out


def _k(n: int) -> str:
    return f"{n // 1000}k" if n >= 1000 and n % 1000 == 0 else str(n)


def rl_updates(meta: dict[str, Any]) -> int:
    """Gradient updates the RL algorithm itself ran: recorded as ``rl_updates``; for older
    off-policy policies derived from SB3's rule (one ``train`` call every ``train_freq`` steps
    once past ``learning_starts``, ``gradient_steps`` updates each)."""
    if "rl_updates" in meta:
        return int(meta["rl_updates"])
    cfg, steps = meta.get("config", {}), int(meta.get("steps", 0))
    if "learning_starts" not in cfg:
        raise ValueError("policy meta records neither rl_updates nor learning_starts")
    after = max(0, steps - int(cfg["learning_starts"]))
    return after // int(cfg.get("train_freq", 1)) * int(cfg.get("gradient_steps", 1))


def policy_training_seeds(meta: dict[str, Any]) -> dict[str, list[int]]:
    """The seed ranges that trained a policy: its recorded ``trained_on``, else (policies
    exported before it was recorded) derived from its config and seed."""
    if "trained_on" in meta:
        return {k: list(v) for k, v in meta["trained_on"].items()}
    return policy_trained_on(meta.get("config", {}), int(meta.get("seed", 0)))


def trained_with(meta: dict[str, Any]) -> str:
    """What ran, phase by phase, e.g. ``bc (20k updates) + td3 (0 updates)``: behaviour
    cloning, DAgger refits and the RL algorithm's own gradient updates (for TD3/DDPG the
    actor moves on every ``policy_delay``-th update after the critic warm-up)."""
    cfg, algorithm = meta.get("config", {}), str(meta.get("algorithm", "unknown"))
    parts = []
    if int(cfg.get("bc_updates", 0) or 0) and int(cfg.get("demo_episodes", 0) or 0):
        parts.append(f"bc ({_k(int(cfg['bc_updates']))} updates)")
    rounds = int(cfg.get("dagger_rounds", 0) or 0)
    if parts and rounds:
        parts.append(f"dagger ({rounds} rounds, {_k(rounds * int(cfg['bc_refit_updates']))} "
                     "updates)")
    n = rl_updates(meta)
    if algorithm in ("td3", "ddpg") and n:
        frozen = int(cfg.get("critic_warmup_updates", 0) or 0) if parts else 0
        delay = int(cfg.get("policy_delay", 1)) if algorithm == "td3" else 1
        actor = sum(1 for u in range(frozen + 1, n + 1) if u % delay == 0)
        bc = f", +bc weight {cfg['bc_weight']:g}" if parts and cfg.get("bc_weight") else ""
        parts.append(f"{algorithm} ({_k(n)} updates, {_k(actor)} actor{bc})")
    else:
        parts.append(f"{algorithm} ({_k(n)} updates)")
    return " + ".join(parts)
