"""Data paths and run profiles, in one place.

Every path the pipeline writes is built from one data root (``H2R_DATA_ROOT``, default
``<repo>/data``) so tests and users can point a whole run elsewhere. Profiles scale the
expensive steps: ``smoke`` for tests, ``quick`` for the demo on a laptop CPU, ``paper`` for the
paper's settings on a GPU.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal, TypedDict

from h2r_pipeline.storage.names import (
    check_asset_name,
    check_batch_name,
    check_partition_key,
    check_video_id,
)

ProfileName = Literal["smoke", "quick", "paper"]
PROFILES: tuple[str, ...] = ("smoke", "quick", "paper")

REPO_ROOT = Path(__file__).resolve().parent.parent


def data_root() -> Path:
    """The data root: ``$H2R_DATA_ROOT`` if set, else ``<repo>/data``.

    Only local (or mounted shared) folders are supported; an object-store URI is refused
    instead of silently becoming a local folder named ``s3:`` (docs/scaling-out.md).
    """
    raw = os.environ.get("H2R_DATA_ROOT", str(REPO_ROOT / "data"))
    if "://" in raw:
        raise ValueError(f"H2R_DATA_ROOT={raw!r}: object-store URIs are not supported; "
                         "use a local or mounted shared folder")
    return Path(raw).resolve()


@dataclass(frozen=True)
class DataPaths:
    """The layout under the data root (see DESIGN.md)."""

    root: Path

    @property
    def raw(self) -> Path:
        return self.root / "raw"

    @property
    def warehouse(self) -> Path:
        return self.root / "warehouse"

    @property
    def artifacts(self) -> Path:
        return self.root / "artifacts"

    @property
    def duckdb(self) -> Path:
        return self.root / "h2r.duckdb"

    @property
    def policies(self) -> Path:
        """Committed policy checkpoints (with a manifest), reused instead of retraining.

        ``<root>/policies`` when the data root has its own, else the ones committed in the
        repository's ``data/policies`` (so a data root elsewhere still finds them).
        """
        return _own_or_committed(self.root, "policies")

    @property
    def models(self) -> Path:
        """Committed small vision models (with a manifest); same lookup as ``policies``."""
        return _own_or_committed(self.root, "models")

    @property
    def drl_comparison(self) -> Path:
        """Committed results of the DRL comparison (``robot_imitation.drl_comparison``); same
        lookup as ``policies``."""
        return _own_or_committed(self.root, "drl_comparison")

    def batch_dir(self, batch: str) -> Path:
        """``raw/<batch>``; an unsafe batch name raises ``storage.names.UnsafeNameError``."""
        return self.raw / check_batch_name(batch)

    def artifact_dir(self, asset: str, partition: str | None = None) -> Path:
        """``artifacts/<asset>/<partition>`` (``_all`` when unpartitioned), names checked."""
        return self.artifacts / check_asset_name(asset) / (
            check_partition_key(partition) if partition is not None else "_all")

    def video_dir(self, asset: str, partition: str | None, video_id: str) -> Path:
        """One video's folder in an asset's artifacts, the video id checked too."""
        return self.artifact_dir(asset, partition) / check_video_id(video_id)

    @classmethod
    def default(cls) -> DataPaths:
        return cls(data_root())


def _own_or_committed(root: Path, name: str) -> Path:
    own = root / name
    committed = REPO_ROOT / "data" / name
    return own if own.is_dir() or not committed.is_dir() else committed


def default_profile() -> str:
    """The run profile: ``$H2R_PROFILE`` if set, else ``quick``."""
    p = os.environ.get("H2R_PROFILE", "quick")
    if p not in PROFILES:
        raise ValueError(f"H2R_PROFILE={p!r}: expected one of {', '.join(PROFILES)}")
    return p


# --------------------------------------------------------------------------------------------
# TSM run profiles (the Action Understanding Module's training runs)


class TSMProfile(TypedDict, total=False):
    """The TSM training settings a run profile may set: fields of ``tsm_config.TrainConfig``.

    A profile names only what it changes; every other field keeps ``TrainConfig``'s default,
    the paper's reference recipe, which is written there and nowhere else."""

    #: torchvision ResNet depth (Table 3 compares resnet34/50/101), or ``efficientnet_lite0``.
    backbone: str
    #: ImageNet weights: a local torchvision state dict, or ``imagenet`` for EfficientNet-Lite0's
    #: packaged ones; None trains from scratch.
    pretrained_path: str | None
    #: Frames per clip T (the paper samples 8).
    n_segments: int
    #: Square input side in pixels.
    size: int
    #: Training epochs.
    epochs: int
    #: Clips per optimiser step.
    batch_size: int
    #: ``sgd`` (the reference recipe) or ``adamw``.
    optimizer: str
    #: Learning rate for a batch of 64 clips, scaled linearly to ``batch_size``.
    base_lr: float
    #: Weight decay on conv and linear weights.
    weight_decay: float
    #: ``step`` (decay at ``lr_steps``) or ``cosine`` (to 0 over the run).
    schedule: str
    #: Epochs at which the step schedule decays the learning rate.
    lr_steps: tuple[int, ...]
    #: Linear warm-up from 0, in epochs.
    warmup_epochs: float
    #: Dropout before the classifier.
    dropout: float
    #: Smallest training crop, as a fraction of the frame area.
    min_crop_area: float
    #: Largest aspect-ratio change of a training crop.
    max_aspect_jitter: float
    #: Brightness, contrast and saturation jitter strength.
    colour_jitter: float
    #: Zero-initialise the last BN of each residual branch (training from scratch).
    zero_init_residual: bool
    #: Network input: ``rgb`` (the paper), ``gray_diff`` or ``rgb_diff``.
    modality: str
    #: Leading epochs trained at ``coarse_shape`` (coarse-to-fine; 0: none).
    coarse_epochs: int
    #: (segments, size) of the coarse epochs.
    coarse_shape: tuple[int, int]
    #: Test clips per video.
    test_clips: int
    #: Three crops per test clip (the paper's "3 crops").
    three_crop: bool
    #: CPU threads for torch (None: torch's default).
    num_threads: int | None
    #: DataLoader worker processes.
    num_workers: int
    #: Channels-last memory format (faster convolutions on CPU).
    channels_last: bool
    #: bfloat16 autocast of the forward pass.
    bf16: bool


_TSM_PROFILES: dict[str, TSMProfile] = {
    # tests: a tiny network that trains in seconds
    "smoke": TSMProfile(backbone="resnet18", n_segments=4, size=32, epochs=1, batch_size=4,
                        base_lr=0.05, schedule="cosine", num_threads=1, channels_last=False),
    # a 2-core CPU: temporal shift in the inverted-residual blocks of ImageNet EfficientNet-Lite0
    # (the packaged weights, as the TSM paper does for MobileNetV2) on the rgb_diff input (the
    # colour of frame t and two luma differences; ImageNet fills the RGB filters of the widened
    # stem), AdamW with a cosine schedule, 10 epochs of which 3 coarse (4 frames of 80 px).
    # On the 1155 train clips of std400 + std1200 its best epoch (9th, 94.4% validation top-1,
    # after 19.2 min) scores 92.8% on the 320 test clips; the 10 epochs took 22.0 min with 2
    # threads (data/models/tsm_quick/manifest.json). The ResNet-18 from scratch on gray_diff
    # that this profile trained before scores 75.3% on the same clips (14 epochs, 24 min).
    # bf16 autocast where the CPU has it natively (see TrainConfig.bf16), lighter crops,
    # dropout 0.2
    "quick": TSMProfile(backbone="efficientnet_lite0", pretrained_path="imagenet", n_segments=8,
                        size=112, epochs=10, batch_size=8, optimizer="adamw", base_lr=0.008,
                        weight_decay=0.01, schedule="cosine", warmup_epochs=1.0, dropout=0.2,
                        min_crop_area=0.85, max_aspect_jitter=1.15, colour_jitter=0.2,
                        num_threads=2, bf16=True, modality="rgb_diff", zero_init_residual=True,
                        coarse_epochs=3, coarse_shape=(4, 80)),
    # the paper's settings on a GPU: ResNet-50 8 x 224, SGD, step schedule, 8 clips x 3 crops
    "paper": TSMProfile(backbone="resnet50", n_segments=8, size=224, epochs=50, batch_size=64,
                        base_lr=0.01, schedule="step", lr_steps=(20, 40), test_clips=8,
                        three_crop=True, num_threads=None, num_workers=4),
}
#: The TSM settings of each run profile (``PROFILES``), read-only; ``TrainConfig.profile``
#: reads them
TSM_PROFILES: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {name: MappingProxyType(dict(p)) for name, p in _TSM_PROFILES.items()})


# ---------------------------------------------------------------------------------------------
# RL run profiles (robot_imitation.rl_configs reads them; defs/robot.py, scaleout/ too)
# ---------------------------------------------------------------------------------------------
#: objects in a scene by default (the paper: 19 sampled from the training set); the scene
#: (``SceneConfig``), env factory, evaluation, execution, assets and Ray training refer to it
N_OBJECTS = 19


@dataclass(frozen=True)
class RLProfile:
    """What one run profile trains and evaluates for the robot primitives (Sec. 3.3, Sec. 4)."""

    #: training steps per primitive; ``paper`` is the paper's ~3.5 M steps (35,000 episodes)
    steps: Mapping[str, int]
    #: the TD3 configuration trained (``rl_configs.default_config``): ``fast`` ours, ``paper``
    #: Table 4; the baselines always train their own defaults
    td3_configuration: str
    #: overrides of the off-policy baselines (SAC, DDPG): an earlier start, a smaller buffer
    off_policy_baseline_overrides: Mapping[str, int]
    #: overrides every algorithm gets (small nets, frequent checkpoints); empty: none
    small: Mapping[str, Any]
    #: further overrides per configuration family ("td3", "sac", "ppo")
    small_by_family: Mapping[str, Mapping[str, int]]
    #: TD3 fields capped at these values (min with the configuration's own)
    td3_caps: Mapping[str, int]
    #: the profile's configuration replaces the one an asset names (tests must stay small)
    overrides_named_configuration: bool
    #: seeded evaluation episodes per policy (the bar is judged over >= 100)
    evaluation_episodes: int


def _per_action(steps: int) -> dict[str, int]:
    return {action: steps for action in ("reach", "pick", "move", "put")}


RL_PROFILES: dict[str, RLProfile] = {
    "smoke": RLProfile(
        steps=_per_action(1_000), td3_configuration="fast",
        off_policy_baseline_overrides={"learning_starts": 1_000, "buffer_size": 200_000},
        small={"net_arch": (32, 32), "checkpoint_every": 500},
        small_by_family={"td3": {"learning_starts": 200, "batch_size": 64, "buffer_size": 5_000},
                         "sac": {"learning_starts": 200, "batch_size": 64, "buffer_size": 5_000},
                         "ppo": {"n_steps": 256, "batch_size": 64, "n_epochs": 2}},
        td3_caps={"demo_episodes": 3, "bc_updates": 200, "critic_warmup_updates": 100,
                  "dagger_rounds": 1, "dagger_episodes": 1, "bc_refit_updates": 100},
        overrides_named_configuration=True, evaluation_episodes=3),
    # quick = TD3Config.fast up to its learning start: the demonstration phase (DART + BC),
    # which alone met the bar for all four; its RL fine-tuning collapsed in our runs
    "quick": RLProfile(
        steps=_per_action(2_000), td3_configuration="fast",
        off_policy_baseline_overrides={"learning_starts": 1_000, "buffer_size": 200_000},
        small={}, small_by_family={}, td3_caps={}, overrides_named_configuration=False,
        evaluation_episodes=100),
    "paper": RLProfile(
        steps=_per_action(3_500_000), td3_configuration="paper",
        off_policy_baseline_overrides={}, small={}, small_by_family={}, td3_caps={},
        overrides_named_configuration=False, evaluation_episodes=100),
}


# the DRL comparison (robot_imitation/drl_comparison.py, defs/drl_comparison.py)


@dataclass(frozen=True)
class DRLComparisonProfile:
    """One protocol for the five algorithms of the DRL comparison (Table 7, Figs. 12-14):
    the same env, step budget, seeds, demonstrations and evaluation scenes for each."""

    #: environment steps of every run (every algorithm, action, prior and seed)
    steps: int
    #: training seeds; each algorithm runs each of them
    seeds: tuple[int, ...]
    #: planner demonstrations of the "demos" prior (replay buffer of the off-policy methods
    #: and behaviour-cloning data of all five) and the cloning updates
    demo_episodes: int
    bc_updates: int
    #: env steps of uniform random actions before the first update, off-policy methods
    #: without demonstrations (with them the cloned actor acts from the first step); the
    #: Welford statistics freeze at this step (or on the demonstrations)
    learning_starts: int
    #: held-out evaluation episodes of each run's final policy (``splits.RL_EVALUATION``)
    evaluation_episodes: int
    #: overrides of the off-policy methods (TD3, DDPG, SAC) and of the on-policy ones
    off_policy: Mapping[str, Any]
    on_policy: Mapping[str, Any]
    #: overrides of every run (small nets in tests)
    common: Mapping[str, Any]
    #: steps of the paper-faithful TD3 (Table 4 unchanged, no demonstrations) per action;
    #: actions not named here do not run it
    paper_td3_steps: Mapping[str, int]
    #: the training env (a name of ``env.ENV_VARIANTS``): the paper's, or a learnable variant
    #: (tier 1 of issue #28: from scratch on ``learnable_cartesian``). Evaluation is always the
    #: paper's success rule (held 10 steps) in the policy's action mode
    env_variant: str = "paper"
    #: the priors (``drl_comparison.PRIORS``) and actions (None: all four) the profile runs
    priors: tuple[str, ...] = ("demos", "none")
    actions: tuple[str, ...] | None = None
    #: per-algorithm overrides on top of ``off_policy`` / ``on_policy``
    by_algorithm: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    #: other profiles whose cells the assets run and pool with this one's (quick: tier 1)
    includes: tuple[str, ...] = ()
    #: tier 2 (prior ``bc_start``): the cloned policy every algorithm starts from, a folder
    #: relative to the repository with ``{action}`` in it, and the scale of the residual each
    #: learns on it (``robot_imitation.residual_start``)
    start_policy: str | None = None
    residual_scale: float = 0.0


#: steps of every tier-1 run (``tier1``): sized to the measured cost, README "DRL comparison"
TIER1_STEPS = 4_000
#: steps of every tier-2 run (``tier2``): sized to the measured cost, README "tier 2"
TIER2_STEPS = 2_500

DRL_COMPARISON_PROFILES: Mapping[str, DRLComparisonProfile] = MappingProxyType({
    # a test's: two seeds, tiny nets, a few hundred steps
    "smoke": DRLComparisonProfile(
        steps=400, seeds=(0, 1, 2), demo_episodes=2, bc_updates=50, learning_starts=100,
        evaluation_episodes=3,
        off_policy={"buffer_size": 5_000, "batch_size": 32, "train_freq": 2},
        on_policy={"n_steps": 128, "batch_size": 32, "n_epochs": 2},
        common={"net_arch": (32, 32), "checkpoint_every": 200, "log_every": 100},
        paper_td3_steps={"reach": 400}),
    # an afternoon on 2 CPU cores (measured: README "DRL comparison"): 5 algorithms x 4
    # actions x 2 priors x 3 seeds of 2500 steps, plus the paper-faithful TD3 for 200k
    # steps on reach; off-policy updates every 2nd step from a buffer that holds the whole run
    # (a checkpoint then stays small), PPO updates after every 625 steps (4 rollouts); 34
    # held-out episodes per run, 102 per algorithm, action and prior
    "quick": DRLComparisonProfile(
        steps=2_500, seeds=(0, 1, 2), demo_episodes=50, bc_updates=2_000,
        learning_starts=500, evaluation_episodes=34,
        off_policy={"buffer_size": 20_000, "train_freq": 2},
        on_policy={"n_steps": 625, "batch_size": 125},
        common={"checkpoint_every": 10_000, "log_every": 1_000},
        paper_td3_steps={"reach": 200_000}, includes=("tier1", "tier2")),
    # tier 1 of issue #28: the five algorithms from scratch on reach in the learnable env with
    # Cartesian tip actions (env.LEARNABLE_CARTESIAN_ENV_KWARGS), the same steps, seeds and
    # held-out scenes each (20 a run, 60 per algorithm); small nets and gamma 0.95
    # (the panda-gym reach recipe) for all, SAC's entropy weight tuned and its learning rate
    # that of the reach recipe; off-policy updates every 2nd step, PPO rollouts of 500 steps.
    # Sized to this session's share of 2 shared cores; the measured cost and the table:
    # README "DRL comparison, tier 1"
    "tier1_smoke": DRLComparisonProfile(
        steps=300, seeds=(0, 1, 2), demo_episodes=0, bc_updates=0, learning_starts=100,
        evaluation_episodes=3, env_variant="learnable_cartesian", priors=("none",),
        actions=("reach",),
        off_policy={"buffer_size": 5_000, "batch_size": 32, "train_freq": 2},
        on_policy={"n_steps": 100, "batch_size": 50, "n_epochs": 2},
        common={"net_arch": (32, 32), "gamma": 0.95, "checkpoint_every": 150,
                "log_every": 100},
        paper_td3_steps={}),
    "tier1": DRLComparisonProfile(
        steps=TIER1_STEPS, seeds=(0, 1, 2), demo_episodes=0, bc_updates=0,
        learning_starts=1_000, evaluation_episodes=20, env_variant="learnable_cartesian",
        priors=("none",), actions=("reach",),
        off_policy={"buffer_size": 50_000, "train_freq": 2},
        on_policy={"n_steps": 500, "batch_size": 100},
        by_algorithm=MappingProxyType({"sac": {"ent_coef": "auto", "learning_rate": 1e-3}}),
        common={"net_arch": (64, 64), "gamma": 0.95, "checkpoint_every": 2_500,
                "checkpoint_seconds": 300.0, "log_every": 500, "anneal_reward": False},
        paper_td3_steps={}),
    # tier 2 of issue #28: the five algorithms fine-tuned from the SAME cloned start per
    # action (data/drl_comparison/starts/<action>: the joint-space clones the committed
    # defaults were once fine-tuned from, kept apart so that a new default's start cannot
    # change the cells' keys), each learning a residual of at
    # most 0.1 per action on it (residual_start.py), in the learnable env (goal reward, as the
    # committed fine-tuning), the same steps, seeds and held-out scenes. Each keeps its own
    # hyperparameters (the "paper" configs: Table 4 for TD3, the authors' for DDPG/SAC, SB3's
    # for PPO) with small shared overrides; sized to 2 shared cores: README "tier 2"
    "tier2_smoke": DRLComparisonProfile(
        steps=200, seeds=(0, 1, 2), demo_episodes=0, bc_updates=0, learning_starts=50,
        evaluation_episodes=2, env_variant="learnable", priors=("bc_start",),
        actions=("put",),
        off_policy={"buffer_size": 5_000, "batch_size": 32, "train_freq": 2},
        on_policy={"n_steps": 100, "batch_size": 50, "n_epochs": 2},
        common={"net_arch": (32, 32), "checkpoint_every": 100, "log_every": 100},
        paper_td3_steps={}, start_policy="data/drl_comparison/starts/{action}",
        residual_scale=0.1),
    "tier2": DRLComparisonProfile(
        steps=TIER2_STEPS, seeds=(0, 1, 2), demo_episodes=0, bc_updates=0,
        learning_starts=500, evaluation_episodes=20, env_variant="learnable",
        priors=("bc_start",), actions=("put",),
        off_policy={"buffer_size": 50_000, "train_freq": 2},
        on_policy={"n_steps": 500, "batch_size": 100},
        common={"net_arch": (128, 128), "checkpoint_every": 2_500,
                "checkpoint_seconds": 300.0, "log_every": 500, "anneal_reward": False},
        paper_td3_steps={}, start_policy="data/drl_comparison/starts/{action}",
        residual_scale=0.1),
    # tier 1 for a GPU or cluster machine: 10 seeds of 200k steps (the bound)
    "tier1_paper": DRLComparisonProfile(
        steps=200_000, seeds=tuple(range(10)), demo_episodes=0, bc_updates=0,
        learning_starts=1_000, evaluation_episodes=100, env_variant="learnable_cartesian",
        priors=("none",), actions=("reach",),
        off_policy={"buffer_size": 200_000}, on_policy={"n_steps": 2_000, "batch_size": 100},
        by_algorithm=MappingProxyType({"sac": {"ent_coef": "auto", "learning_rate": 1e-3}}),
        common={"net_arch": (64, 64), "gamma": 0.95, "checkpoint_every": 20_000,
                "log_every": 5_000, "anneal_reward": False},
        paper_td3_steps={}),
    # the paper's budget (about 3.5 M steps, 35,000 episodes) for a cluster or GPU machine
    "paper": DRLComparisonProfile(
        steps=3_500_000, seeds=(0, 1, 2), demo_episodes=500, bc_updates=20_000,
        learning_starts=10_000, evaluation_episodes=100, off_policy={}, on_policy={},
        common={"checkpoint_every": 50_000, "log_every": 10_000},
        paper_td3_steps={a: 3_500_000 for a in ("reach", "pick", "move", "put")},
        includes=("tier1_paper",)),
})


# object chain run profiles (defs/objects.py)


@dataclass(frozen=True)
class ObjectProfile:
    """How long the object chain's models train under one run profile."""

    #: epochs of the embedded attribute namer (``object_namer_model``)
    namer_epochs: int
    #: training steps of the Video2Command baseline (``video2command_model``)
    v2c_steps: int
    #: training steps of the torchvision hand-object detector (``hoi_detector_model``;
    #: quick: ~3 min on 2 cores)
    hoi_detector_steps: int


OBJECT_PROFILES: dict[str, ObjectProfile] = {
    "smoke": ObjectProfile(namer_epochs=1, v2c_steps=5, hoi_detector_steps=2),
    "quick": ObjectProfile(namer_epochs=15, v2c_steps=600, hoi_detector_steps=60),
    "paper": ObjectProfile(namer_epochs=40, v2c_steps=5000, hoi_detector_steps=5000),
}
