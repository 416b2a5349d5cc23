"""Shared fixtures: tiny real videos written with OpenCV, and an isolated data root."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest


def write_moving_square_video(path: Path, n_frames: int = 24, fps: float = 12.0,
                              size: tuple[int, int] = (96, 72), seed: int = 0) -> Path:
    """A real mp4 of a coloured square crossing a grey background (motion in every frame)."""
    rng = np.random.default_rng(seed)
    w, h = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    colour = tuple(int(c) for c in rng.integers(40, 255, 3))
    for i in range(n_frames):
        frame = np.full((h, w, 3), 120, np.uint8)
        x = int(5 + i * (w - 30) / max(1, n_frames - 1))
        cv2.rectangle(frame, (x, h // 3), (x + 20, h // 3 + 20), colour, -1)
        writer.write(frame)
    writer.release()
    return path


@pytest.fixture
def tiny_batch(tmp_path: Path) -> tuple[Path, str]:
    """A data root with one batch ``tiny`` of three good videos and their annotations."""
    root = tmp_path / "data"
    batch = root / "raw" / "tiny"
    batch.mkdir(parents=True)
    rows = []
    for i, (action, obj, target, cmd) in enumerate(
        [
            ("pick", "red block", "", "pick red block up"),
            ("put_into", "green ball", "yellow bowl", "put green ball into yellow bowl"),
            ("reach", "blue cup", "", "reach blue cup"),
        ]
    ):
        vid = f"tiny_{i:04d}"
        write_moving_square_video(batch / f"{vid}.mp4", seed=i)
        rows.append(dict(video_id=vid, file=f"{vid}.mp4", action=action, object=obj,
                         target=target, command=cmd, split="test", seed=i))
    pd.DataFrame(rows).to_csv(batch / "annotations.csv", index=False)
    return root, "tiny"
