"""Data paths and run profiles, in one place.

Every path the pipeline writes is built from one data root (``H2R_DATA_ROOT``, default
``<repo>/data``) so tests and users can point a whole run elsewhere. Profiles scale the
expensive steps: ``smoke`` for tests, ``quick`` for the demo on a laptop CPU, ``paper`` for the
paper's settings on a GPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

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


# --------------------------------------------------------------------------------------------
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
