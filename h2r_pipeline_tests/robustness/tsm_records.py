"""Tiny labelled clips for TSM training in the crash tests (JPEG frames written with OpenCV)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord
from h2r_pipeline.video_understanding.actions.tsm_config import TrainConfig


def tiny_records(root: str | Path, n: int = 4, n_frames: int = 8) -> list[ClipRecord]:
    """``n`` clips of a square moving left (label 0) or right (label 1), 48 x 36 pixels."""
    root = Path(root)
    records = []
    for i in range(n):
        direction = 1 if i % 2 else -1
        folder = root / f"clip{i}"
        folder.mkdir(parents=True, exist_ok=True)
        paths = []
        for k in range(n_frames):
            frame = np.full((36, 48, 3), 110, np.uint8)
            x = 24 + direction * (k * 2 - n_frames) + i
            cv2.rectangle(frame, (x, 12), (x + 10, 22), (30, 200, 220), -1)
            path = folder / f"{k:03d}.jpg"
            cv2.imwrite(str(path), frame)
            paths.append(str(path))
        records.append(ClipRecord(f"clip{i}", paths, 1 if direction > 0 else 0, "train"))
    return records


def smoke_config(epochs: int) -> TrainConfig:
    """The smoke profile on one thread, so a killed-and-resumed run matches a clean one."""
    return TrainConfig.profile("smoke", epochs=epochs, num_threads=1, seed=0)
