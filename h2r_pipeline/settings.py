"""Data paths and run profiles, in one place.

Every path the pipeline writes is built from one data root (``H2R_DATA_ROOT``, default
``<repo>/data``) so tests and users can point a whole run elsewhere. Profiles scale the
expensive steps: ``smoke`` for tests, ``quick`` for the demo on a laptop CPU, ``paper`` for the
paper's settings on a GPU.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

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
