"""Reduced-frame-rate clips on disk: one folder of JPEG frames per video, indexed by a table.

The downsampled sequence F~ is stored frame by frame so that both branches can read it at
random (TSM samples 8 segments; keyframe extraction streams it) without re-decoding the video.
Frames are streamed from the decoder to disk, so a long video never sits in memory.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.storage.artifacts import atomic_dir, is_cached
from h2r_pipeline.video_understanding.video.frames import DownsampleConfig, downsample_video

JPEG_QUALITY = 90
FRAMES_INDEX = "frames.json"
FRAME_COLUMNS = ["video_id", "frame_index", "timestamp", "path", "width", "height"]


@dataclass(frozen=True)
class ClipFrame:
    """One kept frame of a downsampled clip."""

    video_id: str
    frame_index: int
    timestamp: float
    path: str
    width: int
    height: int


def frame_filename(frame_index: int) -> str:
    return f"{frame_index:06d}.jpg"


def write_clip(
    video_id: str,
    video_path: Path,
    src_fps: float,
    out_dir: Path,
    config: DownsampleConfig,
    key: str,
) -> tuple[list[ClipFrame], bool]:
    """Downsample one video into ``out_dir`` as JPEG frames; return (frames, reused_cache).

    When ``out_dir`` already holds a complete clip made with the same cache ``key`` it is reused
    without decoding the video.
    """
    if is_cached(out_dir, key):
        return load_cached_frames(out_dir), True
    frames: list[ClipFrame] = []
    with atomic_dir(out_dir, key) as tmp:
        for index, ts, frame in downsample_video(video_path, src_fps, config):
            name = frame_filename(index)
            ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                raise RuntimeError(f"{video_path}: could not encode frame {index} as JPEG")
            (tmp / name).write_bytes(buf.tobytes())
            h, w = frame.shape[:2]
            frames.append(ClipFrame(video_id, index, float(ts), str(out_dir / name), w, h))
        if not frames:
            raise RuntimeError(f"{video_path}: no frames decoded")
        # the frame index travels with the folder, so a cache hit needs no decoding
        (tmp / FRAMES_INDEX).write_text(json.dumps([asdict(f) for f in frames]))
    return frames, False


def load_cached_frames(out_dir: Path) -> list[ClipFrame]:
    """The frame index of a complete clip folder."""
    return [ClipFrame(**f) for f in json.loads((out_dir / FRAMES_INDEX).read_text())]


def read_frame(path: str | Path) -> np.ndarray:
    """Read one stored frame (BGR); raises naming the file when it is missing or corrupt."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{path}: frame missing or unreadable")
    return img


def iter_clip(paths: Sequence[str | Path]) -> Iterator[np.ndarray]:
    """Stream a clip's frames in order."""
    for p in paths:
        yield read_frame(p)
