"""Committed models: copy a trained model from the warehouse into ``data/models/<name>_<profile>/``.

The ``tsm_model``, ``object_namer_model`` and ``video2command_model`` assets reuse a committed
``model.pt`` instead of training, so a fresh clone can run the demo in minutes. A manifest beside
each file records how it was made (command, seeds, data, wall-clock, evaluation) so it can be
reproduced and audited.
"""

from __future__ import annotations

import json
import platform
import shutil
import time
from pathlib import Path

import pandas as pd

from h2r_pipeline.settings import DataPaths
from h2r_pipeline.storage.atomic import atomic_write_bytes, sha256_file

#: asset name -> folder prefix under data/models/
MODEL_ASSETS = {"tsm_model": "tsm", "object_namer_model": "namer",
                "video2command_model": "video2command"}


def committed_dir(paths: DataPaths, asset: str, profile: str) -> Path:
    """Where the committed model of ``asset`` for ``profile`` is looked up."""
    return paths.models / f"{MODEL_ASSETS[asset]}_{profile}"


def export_model(paths: DataPaths, asset: str, card: pd.Series, command: str,
                 evaluation: dict | None = None) -> Path:
    """Copy the model a card row points at into ``data/models/`` with its manifest.

    TSM training checkpoints carry optimiser state; they are exported as fp16 weights with
    their training metadata (``action_understanding.export_compact``).
    """
    profile = str(card["profile"])
    # always into this data root's own models/ (a custom root never writes into the repo)
    dest = paths.root / "models" / f"{MODEL_ASSETS[asset]}_{profile}"
    dest.mkdir(parents=True, exist_ok=True)
    source = Path(card["checkpoint"])
    if not source.is_file():
        raise FileNotFoundError(f"{source}: checkpoint of {asset} not found")
    target = dest / "model.pt"
    extra = {k: (v.item() if hasattr(v, "item") else v) for k, v in card.items()
             if k not in ("checkpoint", "checkpoint_sha256")}
    if asset == "tsm_model":
        from h2r_pipeline.video_understanding import tsm_inference as aum

        aum.export_compact(source, target, extra_meta={
            "train_clips": extra.get("train_clips"), "val_clips": extra.get("val_clips"),
            "train_seconds": extra.get("train_seconds")})
    else:
        tmp = target.with_name(".tmp-" + target.name)
        shutil.copyfile(source, tmp)
        tmp.replace(target)
    manifest = {
        "asset": asset,
        "file": target.name,
        "sha256": sha256_file(target),
        "size_bytes": target.stat().st_size,
        "made_by": command,
        "card": extra,
        "evaluation": evaluation or {},
        "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.machine()}, {platform.python_version()}",
    }
    atomic_write_bytes(dest / "manifest.json", json.dumps(manifest, indent=2, default=str).encode())
    return target
