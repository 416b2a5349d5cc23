"""Training of one robot primitive with one algorithm: TD3 (Sec. 3.3) or an RL baseline.

``train_policy`` is the one entry point. A run (``_Runner``) goes through named steps:

1. ``setup``: build the wrapped, vectorised env (``env_factory``) and the model
   (``paper_td3.build_model``), or resume both from the latest step checkpoint;
2. ``seed_with_demonstrations``: planner demonstrations (DART noise optional) into the replay
   buffer, the Welford statistics warmed on them, a behaviour-cloning warm start of the actor,
   DAgger rounds, the TD3+BC labels and the critic warm-up (``demonstrations``), each phase
   resumable mid-way (``checkpoints.PhaseStore``);
3. ``learn``: SB3's loop with a callback that keeps the training curve, decays the
   exploration noise, anneals the reward (Table 2), reports progress and checkpoints;
4. ``finish``: a last checkpoint, the exported ``Policy`` with its ``policy.json`` and the
   curve CSV.

Configurations: ``rl_configs``; the algorithms: ``paper_td3``; the policy format:
``policy``; committed policies and manifests: ``h2r_pipeline.model_store``.
"""

from __future__ import annotations

import json
import math
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from filelock import FileLock
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger as SB3Logger
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from h2r_pipeline.model_store import trained_with
from h2r_pipeline.robot_imitation import checkpoints
from h2r_pipeline.robot_imitation.demonstrations import (
    add_transitions,
    behaviour_clone,
    collect_planner_demonstrations,
    dagger_round,
    merge_rollouts,
    planner_rollouts,
    stack_demonstrations,
)
from h2r_pipeline.robot_imitation.env_factory import (
    EnvFactory,
    build_vec_env,
    merge_normalizer_states,
    normalizer_state,
    set_normalizer,
)
from h2r_pipeline.robot_imitation.paper_td3 import (
    PaperTD3,
    algorithm_class,
    build_model,
    restore_paper_options,
)
from h2r_pipeline.robot_imitation.planner import holding_env_kwargs
from h2r_pipeline.robot_imitation.policy import export_policy
from h2r_pipeline.robot_imitation.rl_configs import (
    AnyConfig,
    PPOConfig,
    SACConfig,
    TD3Config,
    check_algorithm,
    config_to_dict,
    default_config,
)
from h2r_pipeline.robot_imitation.training_curve import read_curve, write_curve
from h2r_pipeline.splits import RL_DAGGER, RL_DEMONSTRATIONS, policy_trained_on

ProgressFn = Callable[[dict[str, Any]], None]


class _TrainingCallback(BaseCallback):
    """Episode bookkeeping, progress reports, noise decay, reward annealing, checkpoints."""

    def __init__(self, runner: _Runner) -> None:
        super().__init__()
        self.r = runner
        n = runner.config.n_envs
        self.ep_return = np.zeros(n)
        self.ep_disc = np.zeros(n)
        self.ep_len = np.zeros(n, dtype=int)
        if runner.resume_sums is not None:  # the episodes in progress when the run was killed
            self.ep_return, self.ep_disc, self.ep_len = (np.array(v) for v in runner.resume_sums)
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
            # SB3 runs this rollout's gradient update after this hook: a resumed run runs it
            sums = [self.ep_return.copy(), self.ep_disc.copy(), self.ep_len.copy()]
            self.r.checkpoint({"pending_train": True, "sums": sums})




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
                 env_factory: EnvFactory | None, stop_at: int | None,
                 demo_cache: Path | None = None) -> None:
        self.action, self.algorithm, self.config = action, algorithm, config
        self.demo_cache = demo_cache
        self.out_dir, self.seed, self.total_steps = out_dir, seed, total_steps
        self.progress, self.stop_at = progress, stop_at
        self.env_kwargs, self.env_factory = env_kwargs, env_factory
        self.state = checkpoints.TrainState()
        self.curve: list[dict[str, Any]] = []
        self._t0 = time.perf_counter()
        self._seconds0 = 0.0
        self._cpu0, self._cpu_start = 0.0, time.process_time()
        self.resumed_from: int | None = None
        #: set by an exact resume: the rollout's update still to run, the episodes' sums
        self.pending_train = False
        self.resume_sums: list[np.ndarray] | None = None
        self._normalizer_frozen = False
        #: mid-phase checkpoints of demonstrations and behaviour cloning
        self.phases = checkpoints.PhaseStore(out_dir, every_s=config.checkpoint_seconds)

    def seconds(self) -> float:
        return self._seconds0 + time.perf_counter() - self._t0

    def cpu_seconds(self) -> float:
        return self._cpu0 + time.process_time() - self._cpu_start

    # -- 1. setup -----------------------------------------------------------------------------
    def setup(self, resume: bool) -> None:
        """Build the env, then a new model or the one of the latest checkpoint."""
        th.set_num_threads(max(1, self.config.torch_threads))
        self.venv = build_vec_env(self.action, self.algorithm, self.config, self.seed,
                                  self.env_kwargs, self.env_factory)
        ckpt = checkpoints.latest_checkpoint(self.out_dir) if resume else None
        if ckpt is None:
            self.model = build_model(self.algorithm, self.config, self.venv, self.seed)
            self._start_from_policy()
        else:
            self._resume(ckpt)

    def _resume(self, ckpt: Path) -> None:
        """Model, replay buffer, TD3+BC labels, normaliser, counts, clocks and curve of
        ``ckpt``."""
        cls = algorithm_class(self.algorithm)
        self.model = cls.load(ckpt / "model.zip", env=self.venv, device=self.config.device)
        restore_paper_options(self.model, self.algorithm, self.config)
        if (ckpt / "replay_buffer.pkl").exists() and isinstance(self.model, OffPolicyAlgorithm):
            self.model.load_replay_buffer(ckpt / "replay_buffer.pkl")
        norm = json.loads((ckpt / "normalizer.json").read_text())
        self.state = checkpoints.TrainState(**json.loads((ckpt / "state.json").read_text()))
        if (ckpt / "bc_data.npz").exists() and isinstance(self.model, PaperTD3):
            with np.load(ckpt / "bc_data.npz") as bc:
                self.model.set_bc_data(bc["obs"], bc["actions"])
        if self.state.actor_frozen_until:
            self.model.actor_frozen_until = self.state.actor_frozen_until  # type: ignore
        frozen = (self.config.freeze_normalizer_after is not None
                  and self.state.steps >= self.config.freeze_normalizer_after)
        set_normalizer(self.venv, norm, frozen)
        self._normalizer_frozen = frozen
        self.curve = read_curve(ckpt / "curve.csv")
        self._seconds0 = self.state.seconds
        self._t0 = time.perf_counter()
        self._cpu0, self._cpu_start = self.state.cpu_seconds, time.process_time()
        self.resumed_from = self.state.steps
        self._restore_reward_progress()
        if (ckpt / checkpoints.RESUME_STATE).exists():
            # exact resume: the envs' episodes, generators and SB3's last observation
            saved = th.load(ckpt / checkpoints.RESUME_STATE, map_location="cpu",
                            weights_only=False)
            checkpoints.restore_resume_state(saved, self.model, self.venv, norm)
            self.pending_train = bool(saved.get("pending_train"))
            self.resume_sums = saved.get("sums")
        else:
            # a checkpoint without them (the final one, or an older run): fresh episodes
            self.model._last_obs = None  # type: ignore[attr-defined]

    def _start_from_policy(self) -> None:
        """Fine-tuning (``TD3Config.init_policy``): the trained actor becomes the residual
        actor's frozen base (or, without a residual, the actor's start), its normaliser is
        used frozen, and the actor waits ``critic_warmup_updates`` for the critic."""
        cfg = self.config
        if not (isinstance(cfg, TD3Config) and cfg.init_policy):
            return
        from h2r_pipeline.robot_imitation.paper_td3 import load_base_actor
        from h2r_pipeline.robot_imitation.policy import load_policy

        base = load_policy(cfg.init_policy)
        if (base.normalizer is None) != (not cfg.normalize):
            raise ValueError(f"{cfg.init_policy}: the policy was trained "
                             f"{'without' if base.normalizer is None else 'with'} observation "
                             f"normalisation; set normalize={base.normalizer is not None}")
        if cfg.residual_scale > 0:
            load_base_actor(self.model, base.actor)
        else:
            for actor in (self.model.actor, self.model.actor_target):  # type: ignore
                actor.mu.load_state_dict(base.actor.state_dict())
        set_normalizer(self.venv, base.normalizer, frozen=True)
        self._normalizer_frozen = True
        if cfg.critic_warmup_updates:
            self.state.actor_frozen_until = cfg.critic_warmup_updates
            self.model.actor_frozen_until = cfg.critic_warmup_updates  # type: ignore

    def _init_policy_meta(self) -> dict[str, Any]:
        """What ``policy.json`` records of the policy a fine-tuning run started from: its
        name (the prior of ``model_store.method_name``), hash, and the seeds it trained on."""
        cfg = self.config
        if not (isinstance(cfg, TD3Config) and cfg.init_policy):
            return {}
        from h2r_pipeline.model_store import method_name, policy_training_seeds

        base = json.loads((Path(cfg.init_policy) / "policy.json").read_text())
        return {"prior": method_name(base),
                "init_policy": {"path": str(cfg.init_policy), "sha256": base.get("sha256"),
                                "algorithm": method_name(base),
                                "trained_with": base.get("trained_with"),
                                "trained_on": policy_training_seeds(base)}}

    def _restore_reward_progress(self) -> None:
        """The reward annealing as ``update_schedules`` last set it before the checkpoint."""
        cfg, steps = self.config, self.state.steps
        last = steps - steps % 1000
        if cfg.anneal_reward and last > 0 and self.venv.has_attr("set_reward_progress"):
            horizon = cfg.reward_anneal_steps or self.total_steps
            self.venv.env_method("set_reward_progress", last / max(1, horizon))

    # -- schedules and reports (called by the callback every step) ----------------------------
    def update_schedules(self, steps: int) -> None:
        """Exploration-noise decay, normaliser freeze and reward annealing at ``steps``."""
        cfg = self.config
        if isinstance(cfg, TD3Config) and cfg.noise_decay_steps > 0:
            self._decay_noise(cfg, steps)
        if (cfg.freeze_normalizer_after is not None and not self._normalizer_frozen
                and steps >= cfg.freeze_normalizer_after):
            self.freeze_normalizer()
        if cfg.anneal_reward and (steps % 1000 < cfg.n_envs or steps >= self.total_steps):
            if self.venv.has_attr("set_reward_progress"):
                horizon = cfg.reward_anneal_steps or self.total_steps
                self.venv.env_method("set_reward_progress", steps / max(1, horizon))

    def _decay_noise(self, cfg: TD3Config, steps: int) -> None:
        """Exploration noise sigma, linear from its start to its final value."""
        frac = min(1.0, steps / cfg.noise_decay_steps)
        sigma = cfg.exploration_noise + frac * (cfg.exploration_noise_final
                                                - cfg.exploration_noise)
        noise = getattr(self.model, "action_noise", None)
        if noise is not None:
            noise._sigma = sigma * np.ones_like(noise._mu)

    def freeze_normalizer(self) -> None:
        set_normalizer(self.venv, normalizer_state(self.venv), frozen=True)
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

    def report_stage(self, stage: str, batch: dict[str, Any]) -> None:
        if self.progress is not None:
            self.progress({"steps": self.state.steps, "episodes": self.state.episodes,
                           "mean_return": float(np.mean(batch["returns"])),
                           "success_rate": float(np.mean(batch["successes"])),
                           "seconds": round(self.seconds(), 2),
                           "cpu_seconds": round(self.cpu_seconds(), 2), "stage": stage})

    def checkpoint_every(self) -> int:
        """TD3-phase steps between checkpoints: the config's, but at least four per run (a
        short run would otherwise checkpoint only at its end); 0 keeps "only at the end"."""
        every = self.config.checkpoint_every
        return min(every, checkpoints.phase_cadence(self.total_steps, saves=4)) if every else 0

    def checkpoint(self, extra: dict[str, Any] | None = None) -> Path:
        """A step checkpoint; ``extra`` (during learning) makes it one that resumes exactly."""
        self.phases.mark_saved()  # the clock cadence counts from any save
        self.state.seconds = self.seconds()
        self.state.cpu_seconds = self.cpu_seconds()
        return checkpoints.save_checkpoint(self.out_dir, self.model, self.venv, self.state,
                                           self.curve, self.config, extra=extra)

    # -- 2. learning from demonstration ---------------------------------------------------------
    def seed_with_demonstrations(self) -> None:
        """Planner demonstrations into the replay buffer (off-policy methods), then the
        policy's behaviour-cloning warm start (any method; TD3 also DAgger and TD3+BC)."""
        cfg = self.config
        if not cfg.demo_episodes or self.resumed_from is not None:
            return
        off_policy = isinstance(self.model, OffPolicyAlgorithm)
        if not off_policy and not cfg.bc_updates:
            raise ValueError(f"{self.algorithm}: demonstrations without behaviour cloning do "
                             "nothing for an on-policy method (set bc_updates)")
        demo_kwargs = self._demonstration_env_kwargs()
        demos = self._demonstrations(cfg.demo_episodes, cfg.demo_noise, demo_kwargs)
        if self.algorithm == "asym_ppo":
            # the policy's input is [noisy | noise-free]; the actor reads only the first half
            demos = [{**d, "obs": np.concatenate([d["obs"], d["obs"]], axis=1),
                      "next_obs": np.concatenate([d["next_obs"], d["next_obs"]], axis=1)}
                     for d in demos]
        norm = self._warm_normalizer(demos)
        batch = stack_demonstrations(demos, norm)
        if cfg.demo_noise > 0:
            self.report_stage("demonstrations", merge_rollouts(demos))
        if off_policy:
            add_transitions(self.model, batch["obs"], batch["next_obs"], batch["action"],
                            batch["reward"], batch["terminated"], batch["truncated"])
        self.state.demo_transitions = len(batch["obs"])
        if isinstance(cfg, TD3Config) and cfg.bc_updates > 0:
            self._warm_start_actor(cfg, batch["obs"], batch["label"], norm, demo_kwargs)
        elif cfg.bc_updates > 0:
            behaviour_clone(self.model, batch["obs"], batch["label"], cfg.bc_updates,
                            cfg.bc_learning_rate, self.seed,
                            progress=checkpoints.BCProgress(self.phases, cfg.bc_updates))
            if isinstance(cfg, PPOConfig):
                log_std = self.model.policy.log_std  # type: ignore[union-attr]
                log_std.data.fill_(math.log(cfg.bc_action_std))
        if cfg.freeze_normalizer_after == 0:
            self.freeze_normalizer()
        self.state.bc_done = True

    def _demonstration_env_kwargs(self) -> dict[str, Any]:
        """The training env's options, with the demonstrations' own tau_d if one is set; a
        demonstration goes on until the goal is held (``planner.holding_env_kwargs``)."""
        demo_kwargs = holding_env_kwargs(self.env_kwargs)
        demo_tau = getattr(self.config, "demo_tau_d", None)
        if demo_tau is not None:
            demo_kwargs["tau_d"] = demo_tau
        return demo_kwargs

    def _warm_start_actor(self, cfg: TD3Config, obs: np.ndarray, act: np.ndarray,
                          norm: dict[str, Any] | None, demo_kwargs: dict[str, Any]) -> None:
        """Behaviour cloning (resumable), DAgger rounds, the TD3+BC labels, critic warm-up."""
        behaviour_clone(self.model, obs, act, cfg.bc_updates, cfg.bc_learning_rate, self.seed,
                        progress=checkpoints.BCProgress(self.phases, cfg.bc_updates))
        for k in range(cfg.dagger_rounds):
            batch, obs, act = dagger_round(
                self.model, norm, self.action, obs, act, round_index=k,
                episodes=cfg.dagger_episodes, seed=self.seed,
                first_scene=RL_DAGGER.start + self.seed + k * cfg.dagger_episodes,
                beta=cfg.dagger_beta * 0.5 ** k, refit_updates=cfg.bc_refit_updates,
                lr=cfg.bc_learning_rate, env_kwargs=demo_kwargs, env_factory=self.env_factory,
                expert=cfg.expert)
            self.state.demo_transitions += len(batch["obs"])
            self.report_stage(f"dagger round {k + 1}", batch)
        if cfg.bc_weight and isinstance(self.model, PaperTD3):
            self.model.set_bc_data(obs, act)
        if cfg.critic_warmup_updates:
            self.state.actor_frozen_until = cfg.critic_warmup_updates
            self.model.actor_frozen_until = cfg.critic_warmup_updates  # type: ignore

    def _demonstrations(self, n_demo: int, noise: float,
                        demo_kwargs: dict[str, Any]) -> list[dict[str, np.ndarray]]:
        """The planner's demonstrations, collected in resumable chunks (``checkpoints``), from
        scene ``RL_DEMONSTRATIONS.start + demo_seed`` on (``demo_seed``: the config's, else
        the training seed)."""
        demo_seed = self.seed if self.config.demo_seed is None else self.config.demo_seed
        first_scene = RL_DEMONSTRATIONS.start + demo_seed

        expert = self.config.expert

        def collect(first: int, n: int, rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
            if noise > 0 or expert != "planner":
                return [planner_rollouts(None, None, self.action, n, first_scene + first,
                                         demo_kwargs, self.env_factory, noise=noise, rng=rng,
                                         expert=expert)]
            return collect_planner_demonstrations(self.action, n, first_scene + first,
                                                  demo_kwargs, self.env_factory)

        if self.demo_cache is None or self.env_factory is not None:
            return checkpoints.resumable_demonstrations(self.phases, n_demo, demo_seed, collect)
        # shared by every run that asks for the same episodes (the DRL comparison's algorithms)
        from h2r_pipeline.storage.artifacts import cache_key, source_digest
        from h2r_pipeline.storage.atomic import atomic_write_bytes

        # the planner's keys as before; another expert's episodes also depend on its code
        by = {} if expert == "planner" else {"expert": expert}
        modules = ["h2r_pipeline.robot_imitation.planner",
                   "h2r_pipeline.robot_imitation.demonstrations",
                   "h2r_pipeline.robot_imitation.env", "h2r_pipeline.robot_imitation.rewards"]
        if expert != "planner":
            modules.append("h2r_pipeline.robot_imitation.experts")
        key = cache_key(action=self.action, episodes=n_demo, seed=demo_seed, noise=noise,
                        env=demo_kwargs, **by, code=source_digest(*modules))
        path = self.demo_cache / f"{self.action}-{key}.pkl"
        path.parent.mkdir(parents=True, exist_ok=True)
        with FileLock(str(path) + ".lock"):  # a second run waits for the first's episodes
            if path.is_file():
                return pickle.loads(path.read_bytes())
            demos = checkpoints.resumable_demonstrations(self.phases, n_demo, demo_seed, collect)
            atomic_write_bytes(path, pickle.dumps(demos))
        return demos

    def _warm_normalizer(self, demos: list[dict[str, np.ndarray]]) -> dict[str, Any] | None:
        """Fill the Welford statistics with the demonstration observations."""
        state = normalizer_state(self.venv)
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
        set_normalizer(self.venv, merged)
        return merged

    # -- 3. learn, 4. finish ------------------------------------------------------------------
    def learn(self) -> None:
        remaining = self.total_steps - self.state.steps
        if remaining > 0:
            cb = _TrainingCallback(self)
            # progress goes through ``progress`` and the curve; without a logger of its own SB3
            # creates an empty /tmp/SB3-<date> folder on every learn()
            self.model.set_logger(SB3Logger(folder=None, output_formats=[]))
            self._run_pending_train()
            self.model.learn(remaining, callback=cb, reset_num_timesteps=self.resumed_from is None,
                             log_interval=10 ** 9)
        self.state.steps = int(self.model.num_timesteps)

    def _run_pending_train(self) -> None:
        """The gradient update SB3 would have run right after the checkpointed rollout (an
        off-policy model past ``learning_starts``), so the resumed run does not skip it."""
        m = self.model
        if not (self.pending_train and isinstance(m, OffPolicyAlgorithm)):
            return
        self.pending_train = False
        if m.num_timesteps > 0 and m.num_timesteps > m.learning_starts and m.gradient_steps > 0:
            m.train(batch_size=m.batch_size, gradient_steps=m.gradient_steps)

    def policy_meta(self) -> dict[str, Any]:
        """What ``policy.json`` records about the run (besides weights and normaliser)."""
        meta = {"action": self.action, "config": config_to_dict(self.config), "seed": self.seed,
                "steps": self.state.steps, "episodes": self.state.episodes,
                "seconds": round(self.seconds(), 2), "cpu_seconds": round(self.cpu_seconds(), 2),
                "env_kwargs": self.env_kwargs,
                "demo_transitions": self.state.demo_transitions,
                "rl_updates": int(getattr(self.model, "_n_updates", 0)),
                "trained_on": policy_trained_on(config_to_dict(self.config), self.seed)}
        meta["learner"] = self.algorithm
        init = self._init_policy_meta()
        if init:
            meta.update(init)
            meta["trained_on"] = _merge_ranges(meta["trained_on"],
                                               init["init_policy"]["trained_on"])
        meta["trained_with"] = trained_with(meta)
        return meta

    def finish(self) -> TrainResult:
        """The last checkpoint, the exported policy and the curve."""
        ckpt = self.checkpoint() if self.config.checkpoint_every else None
        norm = normalizer_state(self.venv)
        policy = export_policy(self.model, self.algorithm, norm, self.policy_meta())
        policy.save(self.out_dir / "policy")
        curve_path = self.out_dir / "curve.csv"
        write_curve(curve_path, self.curve)
        self.venv.close()
        self.phases.clear()  # the step checkpoint and the policy now hold everything
        return TrainResult(self.action, self.algorithm, self.out_dir / "policy", ckpt, curve_path,
                           self.state.steps, self.state.episodes, self.seconds(),
                           self.resumed_from, config_to_dict(self.config))

    def stopped_early(self) -> TrainResult:
        """The result of a run stopped before its end (``stop_after_steps``): no policy."""
        self.venv.close()
        ckpt = checkpoints.latest_checkpoint(self.out_dir)
        steps = json.loads((ckpt / "state.json").read_text())["steps"] if ckpt else 0
        return TrainResult(self.action, self.algorithm, self.out_dir / "policy", ckpt,
                           self.out_dir / "curve.csv", steps, self.state.episodes,
                           self.seconds(), self.resumed_from, config_to_dict(self.config))


def _merge_ranges(a: dict[str, list[int]], b: dict[str, list[int]]) -> dict[str, list[int]]:
    """Seed ranges of both (a name in both: the range that covers the two)."""
    out = {k: list(v) for k, v in a.items()}
    for k, (lo, hi) in b.items():
        out[k] = [min(lo, out[k][0]), max(hi, out[k][1])] if k in out else [lo, hi]
    return out


def _check_request(algorithm: str, config: AnyConfig, total_steps: int) -> None:
    """A clear error for a configuration of the wrong kind or a non-positive step count."""
    if algorithm in ("td3", "ddpg") and not isinstance(config, TD3Config):
        raise ValueError(f"{algorithm} needs a TD3Config/DDPGConfig, got {type(config).__name__}")
    if algorithm == "sac" and not isinstance(config, SACConfig):
        raise ValueError(f"sac needs a SACConfig, got {type(config).__name__}")
    if algorithm in ("ppo", "asym_ppo") and not isinstance(config, PPOConfig):
        raise ValueError(f"{algorithm} needs a PPOConfig, got {type(config).__name__}")
    if total_steps <= 0:
        raise ValueError(f"total_steps must be positive, got {total_steps}")


def _base_normalizer_indices(config: AnyConfig, env_kwargs: dict[str, Any]) -> AnyConfig:
    """Fine-tuning in a longer observation than the cloned actor's (``observations``, e.g.
    the hold progress): the frozen normaliser of ``init_policy`` covers the entries it was
    cloned on, so the run normalises those (the appended ones stay raw, in [0, 1])."""
    from dataclasses import replace

    from h2r_pipeline.robot_imitation.observations import PAPER_OBSERVATION, check_observation

    name = check_observation(str(env_kwargs.get("observation", PAPER_OBSERVATION)))
    if (name == PAPER_OBSERVATION or not isinstance(config, TD3Config) or not config.init_policy
            or not config.normalize or config.normalize_indices is not None):
        return config
    from h2r_pipeline.robot_imitation.policy import load_policy

    base = load_policy(config.init_policy)
    if base.normalizer is None:
        return config
    return replace(config, normalize_indices=tuple(int(i) for i in base.normalizer["indices"]))


def train_policy(action: str, algorithm: str = "td3", config: AnyConfig | None = None,
                 out_dir: str | Path = "policy_run", seed: int = 0, total_steps: int = 10_000,
                 progress: ProgressFn | None = None, *, env_kwargs: dict[str, Any] | None = None,
                 env_factory: EnvFactory | None = None, resume: bool = True,
                 stop_after_steps: int | None = None,
                 demo_cache: str | Path | None = None) -> TrainResult:
    """Train one primitive with one algorithm; resume from ``out_dir``'s latest checkpoint.

    ``progress`` receives ``dict(steps, episodes, mean_return, success_rate, seconds)`` every
    ``config.log_every`` steps. ``env_factory`` replaces the paper's env (tests use small envs).
    ``stop_after_steps`` ends the run early (as if killed after the last checkpoint) without
    exporting a policy. ``demo_cache`` is a folder where the planner demonstrations are kept
    and shared with every run that asks for the same ones (same action, number, seed, noise,
    env and planner code). Returns where the policy, checkpoints and curve were written.
    """
    check_algorithm(algorithm)
    config = config or default_config(algorithm)
    _check_request(algorithm, config, total_steps)
    config = _base_normalizer_indices(config, env_kwargs or {})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runner = _Runner(action, algorithm, config, out, seed, total_steps, progress,
                     dict(env_kwargs or {}), env_factory, stop_after_steps,
                     Path(demo_cache) if demo_cache is not None else None)
    runner.setup(resume)
    runner.seed_with_demonstrations()
    runner.learn()
    if stop_after_steps is not None and runner.state.steps < total_steps:
        return runner.stopped_early()
    return runner.finish()
