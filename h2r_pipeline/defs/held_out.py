"""The held-out checks of the video evaluation assets (Tables 3, 5, 6): which evaluated rows a
model's training data touches (``splits.video_overlap_reason``), and the record of what
trained a model that a pipeline run wrote."""

import json
from pathlib import Path

import pandas as pd

from h2r_pipeline.splits import (
    TRAINED_ON_FILE,
    read_trained_on,
    video_overlap_reason,
    video_overlaps,
)
from h2r_pipeline.storage.atomic import atomic_write_text

HELD_OUT_CHECK = "evaluated_on_held_out_data"


def write_trained_on(checkpoint: str | Path, record: dict) -> Path:
    """Write ``trained_on.json`` beside a checkpoint a run trained (``read_trained_on`` reads
    it back)."""
    out = Path(checkpoint).parent / TRAINED_ON_FILE
    atomic_write_text(out, json.dumps(record, indent=2))
    return out


def held_out_rows(rows: pd.DataFrame, raw_videos: pd.DataFrame, checkpoint: str | Path,
                  model: str) -> tuple[pd.DataFrame, list[str]]:
    """``rows`` (``partition``, ``video_id``, ``split``) without the videos that trained the
    model at ``checkpoint``, and the named overlaps (with counts) that were left out."""
    if rows.empty:
        return rows, []
    trained_on = read_trained_on(checkpoint)
    seeds = {}
    if "seed" in raw_videos:
        seeds = dict(zip(zip(raw_videos["partition"], raw_videos["video_id"], strict=True),
                         raw_videos["seed"], strict=True))
    triples = [(str(r.partition), str(r.split), seeds.get((r.partition, r.video_id)))
               for r in rows.itertuples()]
    keep = [video_overlap_reason(*t, trained_on, model) is None for t in triples]
    return rows[keep], video_overlaps(triples, trained_on, model)
