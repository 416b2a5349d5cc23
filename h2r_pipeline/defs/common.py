"""Shared pieces of the Dagster layer: partitions, resources, code versions, metadata helpers."""


import hashlib
import importlib.util
from pathlib import Path

import dagster as dg
import pandas as pd

from h2r_pipeline.settings import DataPaths, data_root, default_profile
from h2r_pipeline.storage.artifacts import manifest_digest
from h2r_pipeline.storage.io_manager import ARTIFACTS_METADATA_KEY
from h2r_pipeline.vocabulary import PRIMITIVES

#: One dynamic partition per batch folder in data/raw/ (the sensor adds new ones).
video_batches = dg.DynamicPartitionsDefinition(name="video_batches")
#: The robot primitives, for policies and their evaluation.
robot_actions = dg.StaticPartitionsDefinition(list(PRIMITIVES))

GROUP_INGEST = "ingest"
GROUP_VIDEO = "video_understanding"
GROUP_ACTION = "action_understanding"
GROUP_ROBOT = "robot_imitation"
GROUP_EVAL = "evaluation"


class H2RPaths(dg.ConfigurableResource):
    """Where the pipeline reads and writes; empty ``root`` means ``$H2R_DATA_ROOT`` or ``data/``."""

    root: str = ""

    @property
    def data(self) -> DataPaths:
        return DataPaths(Path(self.root).resolve() if self.root else data_root())


class H2RProfile(dg.ConfigurableResource):
    """Run profile for expensive steps: smoke (tests), quick (demo), paper (GPU)."""

    name: str = ""

    @property
    def value(self) -> str:
        return self.name or default_profile()


def code_version(*module_names: str) -> str:
    """A code version from the source files of the domain modules an asset calls.

    Changing any of those modules changes the version, so Dagster marks the asset stale and the
    caches keyed on it are invalidated; unrelated edits leave it unchanged. The files are read,
    not imported, so loading the definitions stays cheap (torch is imported only by the steps
    that need it).
    """
    h = hashlib.sha256()
    for name in module_names:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ModuleNotFoundError(f"code_version: no module named {name!r}")
        h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()[:12]


def markdown_preview(df: pd.DataFrame, rows: int = 10) -> dg.MetadataValue:
    """A small markdown table of the first rows, for the asset's metadata page."""
    if df.empty:
        return dg.MetadataValue.md("_(no rows)_")
    return dg.MetadataValue.md(df.head(rows).to_markdown(index=False))


def artifact_metadata(folders: list[Path]) -> dict:
    """Metadata listing artifact folders with their manifest hashes (the IO manager's lineage
    reads the ``artifacts`` key)."""
    files = [{"path": str(f), "sha256": manifest_digest(f)} for f in folders if f.exists()]
    return {ARTIFACTS_METADATA_KEY: dg.MetadataValue.json({"files": files})}


def file_artifact_metadata(paths: list[Path]) -> dict:
    """Metadata listing single artifact files with their hashes."""
    from h2r_pipeline.storage.atomic import sha256_file

    files = [{"path": str(p), "sha256": sha256_file(p)} for p in paths if p.exists()]
    return {ARTIFACTS_METADATA_KEY: dg.MetadataValue.json({"files": files})}


def image_metadata(path: Path) -> dg.MetadataValue:
    """A PNG shown inline on the asset's page (markdown with the image as a data URI)."""
    import base64

    data = base64.b64encode(Path(path).read_bytes()).decode()
    return dg.MetadataValue.md(f"![{Path(path).stem}](data:image/png;base64,{data})")
