"""Tiny synthetic clips for the AUM tests: a square sliding left or right, as files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord
from h2r_pipeline.video_understanding.actions.tsm_config import TrainConfig
from h2r_pipeline.vocabulary import ACTION_NAMES

PUSH_LEFT, PUSH_RIGHT = ACTION_NAMES.index("push_left"), ACTION_NAMES.index("push_right")


def moving_square_frames(direction: int, n_frames: int = 8, size=(48, 36), seed: int = 0):
    """BGR frames of a white square sliding right (+1) or left (-1) over a dark background."""
    rng = np.random.default_rng(seed)
    w, h = size
    y = int(rng.integers(4, h - 14))
    frames = []
    for i in range(n_frames):
        img = np.full((h, w, 3), 30, np.uint8)
        frac = i / (n_frames - 1)
        x = int(4 + (w - 18) * (frac if direction > 0 else 1 - frac))
        img[y:y + 10, x:x + 10] = 230
        frames.append(img)
    return frames


def write_clip(folder: Path, frames) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, f in enumerate(frames):
        p = folder / f"{i:06d}.jpg"
        cv2.imwrite(str(p), f)
        paths.append(str(p))
    return paths


def direction_records(root: Path, n: int, split: str = "train", n_frames: int = 8,
                       first: int = 0):
    """``n`` clips of a square moving right or left; clip i is drawn with seed i (so clips
    from ``first`` >= another set's ``n`` are new scenes, held out from it)."""
    records = []
    for i in range(first, first + n):
        direction = 1 if i % 2 else -1
        paths = write_clip(root / f"{split}{i}", moving_square_frames(direction, n_frames, seed=i))
        records.append(ClipRecord(f"{split}{i}", paths, PUSH_RIGHT if direction > 0 else PUSH_LEFT,
                                  split))
    return records


def write_webm(path: Path, frames, fps: float = 12.0) -> None:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"VP80"), fps, (w, h))
    for f in frames:
        writer.write(f)
    writer.release()


def smoke(**kw) -> TrainConfig:
    """The smoke profile with overrides."""
    return TrainConfig.profile("smoke", **kw)
