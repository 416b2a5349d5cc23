"""Clip records: which frames make up each demonstration clip, its action label and its split.

The Action Understanding Module (Sec. 3.4.2) reads the downsampled frames F~ of a video. Records
come from the ``downsampled_clips`` index of the pipeline (:func:`records_from_index`), from a
synthetic batch folder outside Dagster (:func:`records_from_batch`), or from a local SSv2 copy
(:mod:`.ssv2`).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import pandas as pd

from h2r_pipeline.storage.atomic import atomic_write_bytes
from h2r_pipeline.vocabulary import ACTION_NAMES


@dataclass
class ClipRecord:
    """One clip: its frames in temporal order, the action label and the split.

    ``label`` is an index into ``vocabulary.ACTION_NAMES`` (None when unlabelled). ``frame_paths``
    are image files, or a single video file that is decoded whole when the clip is read.
    """

    video_id: str
    frame_paths: list[str]
    label: int | None
    split: str


def action_index(action: str, where: str = "") -> int:
    """Index of an action name in ``ACTION_NAMES``; ValueError naming ``where`` if unknown."""
    try:
        return ACTION_NAMES.index(action)
    except ValueError:
        raise ValueError(f"{where or 'annotations'}: unknown action {action!r}; expected one of "
                         f"{', '.join(ACTION_NAMES)}") from None


def records_from_index(
    frames_df: pd.DataFrame,
    annotations: pd.DataFrame | None,
    missing: Literal["raise", "skip"] = "raise",
) -> list[ClipRecord]:
    """Clip records from the ``downsampled_clips`` index and a batch's annotations.

    ``frames_df`` has columns ``video_id, frame_index, timestamp, path`` (one row per kept frame);
    ``annotations`` has ``video_id, action, split`` (action may be empty for unlabelled videos).
    Without annotations every clip is unlabelled with split ``"unlabelled"``. A video that is
    annotated but has no frames raises (or is skipped with ``missing="skip"``).
    """
    need = {"video_id", "frame_index", "path"}
    if not need <= set(frames_df.columns):
        raise ValueError(f"frames index lacks columns {sorted(need - set(frames_df.columns))}")
    ordered = frames_df.sort_values(["video_id", "frame_index"], kind="stable")
    paths = {str(v): g["path"].astype(str).tolist() for v, g in ordered.groupby("video_id", sort=False)}
    if annotations is None:
        return [ClipRecord(v, p, None, "unlabelled") for v, p in sorted(paths.items())]
    need = {"video_id", "action", "split"}
    if not need <= set(annotations.columns):
        raise ValueError(f"annotations lack columns {sorted(need - set(annotations.columns))}")
    records, absent = [], []
    for row in annotations.itertuples(index=False):
        vid = str(row.video_id)
        if vid not in paths:
            absent.append(vid)
            continue
        label = None if _is_blank(row.action) else action_index(str(row.action),
                                                                 f"annotations of video {vid}")
        records.append(ClipRecord(vid, paths[vid], label, str(row.split)))
    if absent and missing == "raise":
        raise ValueError(f"{len(absent)} annotated videos have no frames in the index "
                         f"(e.g. {absent[:5]})")
    return records


def holdout_split(records: Sequence[ClipRecord], fraction: float
                  ) -> tuple[list[ClipRecord], list[ClipRecord]]:
    """(train, validation): about ``fraction`` of the records, chosen by a hash of the video id.

    The validation clips pick the best epoch, so they must not come from the test split that the
    accuracy table reports; a hash keeps the choice stable when a batch is re-rendered or grows.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"validation fraction must be in [0, 1), got {fraction}")
    cut = int(round(fraction * 10_000))
    train, val = [], []
    for r in records:
        bucket = int(hashlib.sha1(r.video_id.encode()).hexdigest()[:8], 16) % 10_000
        (val if bucket < cut else train).append(r)
    return train, val


def _is_blank(value: Any) -> bool:
    return value is None or value == "" or (isinstance(value, float) and math.isnan(value))


def extract_clip_frames(
    video_path: str | Path,
    out_dir: str | Path,
    target_fps: float = 8.0,
    max_side: int | None = None,
    jpeg_quality: int = 90,
) -> list[str]:
    """Decode a video, reduce it to ``target_fps`` (F -> F~) and write its frames as JPEG files.

    Uses the pipeline's own downsampling (:func:`frames.downsample`, near-duplicates dropped) so
    clips made here for training match the ``downsampled_clips`` asset. Returns the frame paths in
    temporal order; each file is written atomically.
    """
    from h2r_pipeline.video_understanding.video.frames import DownsampleConfig, downsample_video

    video_path = Path(video_path)
    cap = cv2.VideoCapture(str(video_path))
    fps = float(cap.get(cv2.CAP_PROP_FPS)) if cap.isOpened() else 0.0
    cap.release()
    if not fps > 0:
        raise ValueError(f"{video_path}: cannot be opened as a video with a frame rate")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    config = DownsampleConfig(target_fps=target_fps, max_side=max_side)
    for index, _ts, frame in downsample_video(video_path, fps, config):
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise RuntimeError(f"{video_path}: frame {index} could not be encoded as JPEG")
        path = out_dir / f"{index:06d}.jpg"
        atomic_write_bytes(path, buf.tobytes())
        paths.append(str(path))
    if not paths:
        raise ValueError(f"{video_path}: no frames decoded")
    return paths


def records_from_batch(batch_dir: str | Path, frames_root: str | Path, target_fps: float = 8.0,
                       max_side: int | None = None) -> list[ClipRecord]:
    """Clip records of a synthetic batch folder (``annotations.csv`` + ``<video_id>.mp4``).

    Frames are extracted once with :func:`extract_clip_frames` into ``frames_root/<video_id>/``;
    a folder that already holds frames is reused. The Dagster pipeline gets the same records
    from ``downsampled_clips`` through :func:`records_from_index` instead.
    """
    batch_dir, frames_root = Path(batch_dir), Path(frames_root)
    ann_path = batch_dir / "annotations.csv"
    if not ann_path.is_file():
        raise FileNotFoundError(f"{ann_path}: no annotations in the batch folder")
    ann = pd.read_csv(ann_path, keep_default_na=False)
    records = []
    for row in ann.itertuples(index=False):
        vid = str(row.video_id)
        out = frames_root / vid
        done = out / ".complete"
        if done.exists():
            paths = sorted(str(p) for p in out.glob("*.jpg"))
        else:
            paths = extract_clip_frames(batch_dir / str(row.file), out, target_fps, max_side)
            done.touch()
        label = None if _is_blank(row.action) else action_index(str(row.action), str(ann_path))
        records.append(ClipRecord(vid, paths, label, str(row.split)))
    return records

