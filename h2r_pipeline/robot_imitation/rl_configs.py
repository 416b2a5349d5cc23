"""Configurations of the robot-primitive training (Sec. 3.3, Table 4) and the RL baselines.

``TD3Config.paper()`` is Table 4, ``TD3Config.authors()`` the authors' public code and
``TD3Config.fast()`` ours, for a laptop CPU; SAC, DDPG, PPO and Asym-PPO have their own. A run
profile (``settings.RL_PROFILES``: smoke / quick / paper) picks a configuration and the steps
per primitive (``profile_config``, ``profile_steps``). ``config_to_dict`` / ``config_from_dict``
round-trip a configuration through JSON (policy.json, checkpoints, Ray requests).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from h2r_pipeline.settings import RL_PROFILES, RLProfile

ALGORITHMS: tuple[str, ...] = ("td3", "sac", "ddpg", "ppo", "asym_ppo")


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
    #: scripted-planner demonstrations before training: stored in the replay buffer of the
    #: off-policy methods, and the data of the behaviour-cloning warm start of any method
    demo_episodes: int = 0
    #: the demonstrations' scenes start at ``splits.RL_DEMONSTRATIONS.start + demo_seed``
    #: (None: the training seed); a fixed one gives runs of every seed the same demonstrations
    demo_seed: int | None = None
    #: DART (Laskey et al. 2017): Gaussian noise of this std on the executed demonstration
    #: actions (joint entries), while the clean planner action is the BC label; the noise
    #: shows the actor how the planner recovers from small deviations
    demo_noise: float = 0.0
    #: success threshold tau_d (m) of the env in which demonstrations and DAgger rollouts run
    #: (None: the training env's). A strict one lets the planner's episodes go on into the
    #: goal, so the actor learns to stop and hold there, not only to arrive within 2 cm
    demo_tau_d: float | None = None
    #: who demonstrates and labels (``experts.EXPERTS``): the scripted planner, or the tip
    #: controller on the observation (reach in the Cartesian action mode)
    expert: str = "planner"
    #: behaviour-cloning gradient updates of the actor (PPO: the Gaussian policy's mean) on
    #: the demonstrations before RL (0: none)
    bc_updates: int = 0
    bc_learning_rate: float = 1e-3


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
    #: behaviour-cloning updates after each DAgger round, on all labels so far
    bc_refit_updates: int = 1_000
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
    #: fine-tuning a trained policy (not the paper's): its folder; its actor becomes the
    #: frozen base of a residual actor and its normaliser is used frozen (no demonstrations)
    init_policy: str | None = None
    #: the residual actor a = clip(a_base + scale * r(s)), r zero-initialised (0: plain TD3)
    residual_scale: float = 0.0
    #: a LayerNorm after each hidden layer of the critics
    critic_layer_norm: bool = False
    #: residual actor: weight of the penalty on the residual (in units of its scale) beside
    #: TD3+BC's normalised -Q term (0: plain TD3 actor loss)
    residual_l2: float = 0.0
    #: residual actor: apply the residual penalty only on states where the critic rates the
    #: base's action above the actor's, Q1(s, a_base) > Q1(s, pi(s)) (the Q-filter of Nair et
    #: al. 2018 with the cloned actor as the demonstrator): the residual is free where the
    #: critic finds it better, held to the base elsewhere
    residual_q_filter: bool = False

    @classmethod
    def finetune(cls, init_policy: str | None = None, **overrides: Any) -> TD3Config:
        """TD3 that fine-tunes a cloned actor without collapsing it (ours, not the paper's):
        a zero-initialised residual of at most 0.1 per action on the frozen cloned actor,
        held near zero by a penalty beside TD3+BC's normalised -Q (``residual_l2``),
        LayerNorm critics, 1000 steps of the cloned actor's own noisy rollouts and 3000
        critic-only updates on them before the residual moves (WSRL-style warm-up), the
        cloned actor's normaliser kept frozen. Train it on the learnable env
        (``env.LEARNABLE_ENV_KWARGS``): Table 2 with success ending the episode pays more
        for hovering near the goal than for reaching it. A residual of 0.2 with the plain
        TD3 actor loss and 2000 warm-up updates collapsed every action within 1000 actor
        updates (reach 0.10, pick 0.13, move 0.10, put 0.00 at 2 cm, 30 scenes). This one,
        8000 steps (2000 actor updates), held 10 steps at 2 cm on the 100 scenes of
        ``splits.RL_EVALUATION`` (benchmarks/finetune_vs_bc.py), start -> fine-tuned: reach
        0.91 -> 0.91, pick 0.93 -> 0.94, move 0.85 -> 0.86, put 0.80 -> 0.84: no collapse,
        and gains inside the Wilson intervals. Going on to 16000 steps (6000 actor updates)
        gave pick 0.93, move 0.86, put 0.84 and reach 0.86: nothing better, reach worse.
        Reach again (2026-12-22, 8000 steps each, same 100 scenes, start 0.91): exploration
        noise 0.05 gave 0.88; with the hold observation (``observations``, ``"paper+hold"``)
        and noise 0.05, 0.91; the same with ``residual_scale`` 0.05, 0.91 (1 cm 0.67 -> 0.72,
        3 cm 0.94 -> 0.96, 4 cm 0.96 -> 0.98); with it and ``residual_q_filter``, noise 0.1,
        0.83. None beats the start at 2 cm, so reach stays ``bc+dagger``. With the
        hold observation the touched-but-not-held timeouts fell from 6 to 3, but the residual
        drove more episodes out of the workspace or into the table (3 -> 6). Move and put
        for 20000 steps with ``paper+hold`` (2026-12-22, same 100 scenes, starts 0.84 and
        0.83 under the env code of then): unchanged, 0.86 and 0.86; with ``residual_l2`` 0.3
        and exploration noise 0.1 -> 0.03 (``exploration_noise_final``, ``noise_decay_steps``
        20000), 0.87 and 0.88; with ``residual_l2`` 0.1 and that noise, move 0.90 (README
        "Status"). On 100 fresh scenes (100100..) these score move 0.88, put 0.88, level with
        the 6k-step policies (0.90, 0.88): the gains are within the noise. Reach in the
        Cartesian mode (``learnable_cartesian_measured``, ``paper+goal``), from a clone of the
        tip controller (``experts``, 0.97) with ``residual_l2`` 0.1 and that noise, 15000
        steps: 0.99 on the same 100 scenes, the committed reach. Pick with that recipe from
        its ``bc+dagger`` start, stages chosen on the 30 selection scenes: 20k 0.95 (the
        committed pick) and 30k 0.94 on the 100 held-out scenes, the start 0.95 (README
        "Status"). Put in the Cartesian mode from a clone of the carry controller (0.93 on
        the same scenes): this recipe at 10k steps 0.89; ``residual_scale`` 0.05,
        ``residual_l2`` 0.3 and noise 0.05 -> 0.02, 10k steps, 0.91; neither beats the
        clone."""
        return replace(cls(name="finetune", net_arch=(256, 256), learning_rate_actor=1e-4,
                           learning_rate_critic=1e-3, buffer_size=100_000,
                           learning_starts=1_000, random_steps=0, exploration_noise=0.1,
                           exploration_noise_final=0.1, gamma=0.98,
                           critic_warmup_updates=3_000, freeze_normalizer_after=0,
                           anneal_reward=False, init_policy=init_policy, residual_scale=0.1,
                           residual_l2=1.0, critic_layer_norm=True, train_freq=1, gradient_steps=1,
                           checkpoint_every=5_000), **overrides)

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
        single step within 2 cm as success. Held for the authors' 10 steps (Table 7 now), the
        actors cloned from demonstrations that ended at their first step within 2 mm scored
        reach 69%, pick 0%, move 85%, put 80%. Demonstrations and DAgger episodes now go on
        until the goal is held (``planner.holding_env_kwargs``); retrained on them, reach (500
        demonstrations, 2 DAgger rounds of 50) holds 91% and pick (300, 1 round of 30) 93%,
        while move and put (500, 1 round of 30) gave 83% and 81%, no better than their
        committed actors (benchmarks/policy_success_held.py, 100 held-out seeds). Why TD3
        collapses the cloned actor: benchmarks/td3_finetune_diagnosis.py.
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
    #: after a behaviour-cloning warm start the Gaussian policy's std is set to this (TD3's
    #: exploration sigma, Table 4), so that the first rollouts explore around the cloned mean
    #: as TD3's do; SB3's initial std of 1 would bury it in noise
    bc_action_std: float = 0.2


AnyConfig = TD3Config | SACConfig | PPOConfig


def default_config(algorithm: str, name: str = "paper") -> AnyConfig:
    """The named configuration of an algorithm ("paper", "authors", "fast"; baselines: theirs)."""
    check_algorithm(algorithm)
    if algorithm == "td3":
        makers = {"paper": TD3Config.paper, "authors": TD3Config.authors, "fast": TD3Config.fast,
                  "finetune": TD3Config.finetune}
        if name not in makers:
            raise ValueError(f"unknown TD3 configuration {name!r}; expected one of "
                             f"{', '.join(makers)}")
        return makers[name]()
    if algorithm == "ddpg":
        return DDPGConfig()
    if algorithm == "sac":
        return SACConfig()
    return PPOConfig()


def rl_profile(profile: str) -> RLProfile:
    """The run profile's settings (``settings.RL_PROFILES``); an unknown name raises."""
    if profile not in RL_PROFILES:
        raise ValueError(f"unknown profile {profile!r}; expected one of {', '.join(RL_PROFILES)}")
    return RL_PROFILES[profile]


def profile_steps(profile: str, action: str) -> int:
    """Training steps for a run profile (smoke/quick/paper) and primitive."""
    steps = rl_profile(profile).steps
    if action not in steps:
        raise ValueError(f"unknown action {action!r}; expected one of {', '.join(steps)}")
    return steps[action]


def profile_config(profile: str, algorithm: str = "td3") -> AnyConfig:
    """The configuration a run profile trains with: ``smoke`` a tiny one for tests (small
    nets, a handful of demonstrations), ``quick`` ours (``TD3Config.fast``; the baselines their
    defaults with an early start), ``paper`` the paper's (Table 4) or the authors' values."""
    check_algorithm(algorithm)
    spec = rl_profile(profile)
    if algorithm == "td3":
        cfg: AnyConfig = default_config("td3", spec.td3_configuration)
    else:
        cfg = default_config(algorithm)
        if isinstance(cfg, (TD3Config, SACConfig)) and spec.off_policy_baseline_overrides:
            cfg = replace(cfg, **spec.off_policy_baseline_overrides)
    if not spec.small:
        return cfg
    small: dict[str, Any] = dict(spec.small)
    family = "td3" if isinstance(cfg, TD3Config) else "sac" if isinstance(cfg, SACConfig) else "ppo"
    small.update(spec.small_by_family.get(family, {}))
    if isinstance(cfg, TD3Config):
        small.update({k: min(getattr(cfg, k), cap) for k, cap in spec.td3_caps.items()})
    return replace(cfg, **small)


def asset_config(profile: str, algorithm: str, name: str) -> tuple[AnyConfig, str]:
    """(configuration, its name) a policy asset trains: a profile that overrides named
    configurations (smoke: a few demonstrations, small nets) trains its own whatever the
    named one; the other profiles train the named one."""
    if rl_profile(profile).overrides_named_configuration:
        return profile_config(profile, algorithm), profile
    return default_config(algorithm, name), name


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


def check_algorithm(algorithm: str) -> None:
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; expected one of {', '.join(ALGORITHMS)}")

