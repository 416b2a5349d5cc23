"""TD3 as the paper trains it (Sec. 3.3, Eqs. 9-11, Table 4), and DDPG beside it.

Both are stable-baselines3's algorithms with the paper's options added:

* separate actor and critic learning rates (Table 4: 4e-4 both; the authors' DDPG 1e-4 / 1e-3);
* uniform random actions for ``random_steps`` steps, apart from ``learning_starts``;
* an actor frozen for ``critic_warmup_updates`` updates after a behaviour-cloning warm start;
* for TD3, an optional behaviour-cloning term in the actor loss (TD3+BC, Fujimoto & Gu 2021).

TD3 (Fujimoto et al. 2018) as the paper writes it: the critic target is the clipped double-Q
estimate with target policy smoothing, y = r + gamma (1 - d) min_i Q'_i(s', clip(pi'(s') + eps,
-1, 1)) with eps ~ clip(N(0, sigma~), -c, c) (Eqs. 9-10); the actor follows grad Q_1(s, pi(s))
every d-th update (Eq. 11), and the targets move by Polyak averaging with rate rho.
``build_model`` makes the SB3 model of any of the five algorithms from its configuration.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.utils import polyak_update, update_learning_rate
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.td3.policies import TD3Policy

from h2r_pipeline.robot_imitation.asym_ppo import AsymmetricActorCriticPolicy
from h2r_pipeline.robot_imitation.rl_configs import AnyConfig, PPOConfig, SACConfig, TD3Config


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
    #: residual actor: weight of mean((a - a_base)^2 / scale^2) beside -lambda Q
    residual_l2: float = 0.0
    #: residual actor: the penalty only where Q1(s, a_base) > Q1(s, pi(s)) (a Q-filter)
    residual_q_filter: bool = False
    bc_obs: th.Tensor | None = None
    bc_actions: th.Tensor | None = None

    def set_bc_data(self, obs: np.ndarray, actions: np.ndarray) -> None:
        self.bc_obs = th.as_tensor(obs, dtype=th.float32, device=self.device)
        self.bc_actions = th.as_tensor(actions, dtype=th.float32, device=self.device)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "bc_obs", "bc_actions"]

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """SB3's TD3 update, or with ``bc_weight`` the TD3+BC one: the critic step of Eqs.
        9-10 every update and, every ``policy_delay``-th, the actor step of Eq. 11
        regularised towards the expert labels, then the Polyak target updates."""
        residual = bool(self.residual_l2) and hasattr(self.actor.mu, "base")
        if (not self.bc_weight or self.bc_obs is None) and not residual:
            return super().train(gradient_steps, batch_size)
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        actor_losses, critic_losses, bc_losses = [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            critic_losses.append(self._critic_step(data))
            if self._n_updates % self.policy_delay == 0:
                actor_loss, bc_loss = (self._residual_actor_step(data) if residual
                                       else self._actor_step(data, batch_size))
                actor_losses.append(actor_loss)
                bc_losses.append(bc_loss)
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/critic_loss", float(np.mean(critic_losses)))
        if actor_losses:
            self.logger.record("train/actor_loss", float(np.mean(actor_losses)))
            self.logger.record("train/bc_loss", float(np.mean(bc_losses)))

    def _critic_step(self, data: Any) -> float:
        """Eqs. 9-10: the clipped double-Q target with target policy smoothing,
        y = r + gamma (1 - d) min_i Q'_i(s', clip(pi'(s') + eps, -1, 1)), and one Adam step
        on sum_i MSE(Q_i(s, a), y); returns the critic loss."""
        with th.no_grad():
            noise = data.actions.clone().data.normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(data.next_observations) + noise).clamp(-1, 1)
            next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
            min_next_q, _ = th.min(next_q, dim=1, keepdim=True)
            y = data.rewards + (1 - data.dones) * self.gamma * min_next_q
        critic_loss = sum(th.nn.functional.mse_loss(q, y)
                          for q in self.critic(data.observations, data.actions))
        self.critic.optimizer.zero_grad()
        critic_loss.backward()
        self.critic.optimizer.step()
        return float(critic_loss.item())

    def _residual_actor_step(self, data: Any) -> tuple[float, float]:
        """Eq. 11 for a residual actor, held near its base: one Adam step on
        -lambda mean Q_1(s, pi(s)) + residual_l2 mean(((pi(s) - a_base(s)) / scale)^2),
        lambda = bc_alpha / mean |Q_1| (TD3+BC's normalisation, Fujimoto & Gu 2021); with
        ``residual_q_filter`` the penalty counts only the states where Q_1 rates the base's
        action above the actor's; returns (actor loss, the residual term)."""
        obs = data.observations
        action = self.actor(obs)
        q = self.critic.q1_forward(obs, action)
        lam = self.bc_alpha / q.abs().mean().detach().clamp_min(1e-6)
        mu = self.actor.mu
        with th.no_grad():
            base = mu.base_action(self.actor.extract_features(obs,
                                                              self.actor.features_extractor))
        per_state = (((action - base) / mu.scale) ** 2).mean(dim=1, keepdim=True)
        if self.residual_q_filter:
            with th.no_grad():
                keep = (self.critic.q1_forward(obs, base) > q.detach()).float()
            per_state = keep * per_state
        reg = per_state.mean()
        actor_loss = -lam * q.mean() + self.residual_l2 * reg
        self.actor.optimizer.zero_grad()
        actor_loss.backward()
        self.actor.optimizer.step()
        return float(actor_loss.item()), float(reg.item())

    def _actor_step(self, data: Any, batch_size: int) -> tuple[float, float]:
        """Eq. 11 with the TD3+BC term: one Adam step on -lambda mean Q_1(s, pi(s)) +
        bc_weight MSE(pi(s_e), a_e), lambda = bc_alpha / mean |Q_1|; returns (actor loss, BC
        loss)."""
        q = self.critic.q1_forward(data.observations, self.actor(data.observations))
        lam = self.bc_alpha / q.abs().mean().detach().clamp_min(1e-6)
        idx = th.randint(0, len(self.bc_obs), (batch_size,), device=self.device)
        bc = th.nn.functional.mse_loss(self.actor(self.bc_obs[idx]), self.bc_actions[idx])
        actor_loss = -lam * q.mean() + self.bc_weight * bc
        self.actor.optimizer.zero_grad()
        actor_loss.backward()
        self.actor.optimizer.step()
        return float(actor_loss.item()), float(bc.item())


class ResidualTD3Policy(TD3Policy):
    """TD3's policy for fine-tuning a cloned actor: the actor is ``policy.ResidualActor`` (the
    frozen base of ``base_spec`` plus a zero-initialised residual of at most
    ``residual_scale`` per action, so fine-tuning starts at the base exactly and cannot
    saturate the action), and with ``critic_layer_norm`` a LayerNorm after each hidden layer
    of the critics (RLPD, Ball et al. 2023: it keeps Q from overrating unseen actions)."""

    def __init__(self, *args: Any, residual_scale: float = 0.0,
                 base_spec: list | None = None, critic_layer_norm: bool = False,
                 **kwargs: Any) -> None:
        self.residual_scale = float(residual_scale)
        self.base_spec = base_spec
        self.critic_layer_norm = bool(critic_layer_norm)
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "residual_scale": self.residual_scale,
                "base_spec": self.base_spec, "critic_layer_norm": self.critic_layer_norm}

    def make_actor(self, features_extractor: Any = None) -> Any:
        from h2r_pipeline.robot_imitation.policy import ResidualActor, _build_from_spec

        actor = super().make_actor(features_extractor)
        if self.base_spec is not None and self.residual_scale > 0:
            last = [m for m in actor.mu.modules() if isinstance(m, th.nn.Linear)][-1]
            th.nn.init.zeros_(last.weight)
            th.nn.init.zeros_(last.bias)
            actor.mu = ResidualActor(_build_from_spec(self.base_spec), actor.mu,
                                     self.residual_scale).to(self.device)
        return actor

    def make_critic(self, features_extractor: Any = None) -> Any:
        critic = super().make_critic(features_extractor)
        if not self.critic_layer_norm:
            return critic
        for idx, q_net in enumerate(list(critic.q_networks)):
            linears = [m for m in q_net if isinstance(m, th.nn.Linear)]
            layers: list[th.nn.Module] = []
            for m in q_net:
                layers.append(m)
                if isinstance(m, th.nn.Linear) and m is not linears[-1]:
                    layers.append(th.nn.LayerNorm(m.out_features))
            new = th.nn.Sequential(*layers).to(self.device)
            critic.add_module(f"qf{idx}", new)
            critic.q_networks[idx] = new
        return critic


def load_base_actor(model: BaseAlgorithm, base: th.nn.Module) -> None:
    """Copy a trained actor (a ``Policy.actor``) into the frozen base of a residual TD3
    model's actor and target actor."""
    for actor in (model.actor, model.actor_target):  # type: ignore[attr-defined]
        actor.mu.base.load_state_dict(base.state_dict())


class PaperDDPG(_PaperOffPolicyMixin, DDPG):
    """SB3's DDPG with separate actor and critic learning rates (authors: 1e-4 / 1e-3)."""


def build_model(algorithm: str, config: AnyConfig, venv: VecEnv, seed: int) -> BaseAlgorithm:
    """A new SB3 model of ``algorithm`` with ``config``'s hyperparameters on ``venv``."""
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
        policy: Any = "MlpPolicy"
        if algorithm == "td3":
            kwargs.update(policy_delay=config.policy_delay, target_policy_noise=config.target_noise,
                          target_noise_clip=config.noise_clip)
            if config.residual_scale > 0 or config.critic_layer_norm:
                policy = ResidualTD3Policy
                kwargs["policy_kwargs"].update(
                    residual_scale=config.residual_scale,
                    base_spec=_base_spec(config) if config.residual_scale > 0 else None,
                    critic_layer_norm=config.critic_layer_norm)
        model = cls(policy, **kwargs, **common)
        restore_paper_options(model, algorithm, config)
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


def _base_spec(config: TD3Config) -> list:
    """The layer spec of ``config.init_policy``'s actor (the residual actor's base)."""
    from h2r_pipeline.robot_imitation.policy import _layer_spec, load_policy

    if not config.init_policy:
        raise ValueError("residual_scale > 0 needs init_policy: the actor to fine-tune")
    return _layer_spec(load_policy(config.init_policy).actor)


def algorithm_class(algorithm: str) -> type[BaseAlgorithm]:
    """The SB3 class that loads a checkpoint of ``algorithm``."""
    return {"td3": PaperTD3, "ddpg": PaperDDPG, "sac": SAC, "ppo": PPO, "asym_ppo": PPO}[algorithm]


def restore_paper_options(model: BaseAlgorithm, algorithm: str, config: AnyConfig) -> None:
    """Set the paper's options (not saved by SB3) on a new or reloaded TD3/DDPG model."""
    if algorithm in ("td3", "ddpg"):
        assert isinstance(config, TD3Config)
        model.actor_lr = config.learning_rate_actor  # type: ignore[attr-defined]
        model.critic_lr = config.learning_rate_critic  # type: ignore[attr-defined]
        model.random_steps = config.random_steps  # type: ignore[attr-defined]
        if algorithm == "td3":
            model.bc_weight, model.bc_alpha = config.bc_weight, config.bc_alpha  # type: ignore
            model.residual_l2 = config.residual_l2  # type: ignore[attr-defined]
            model.residual_q_filter = config.residual_q_filter  # type: ignore[attr-defined]


