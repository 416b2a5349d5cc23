"""Frame-rate reduction and near-duplicate removal: F -> F~ (Sec. 3.1 and the AUM, Sec. 3.4.2).

The paper downsamples the raw frames F = {f_1..f_n} to F~ = {f~_1..f~_m}, m < n, "to optimize
runtime and match the training data frame rate" of the Action Understanding Module, "removing
duplicate or minimally altered frames". ``downsample`` does both in one streaming pass:
uniform resampling by time stamps, then dropping frames that barely differ from the last kept
one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np

#: longer side of the grey thumbnail that near-duplicate detection compares
DEDUP_THUMB_SIDE = 64
#: the thumbnail difference is averaged per tile of a DEDUP_GRID x DEDUP_GRID grid
DEDUP_GRID = 4


@dataclass
class DownsampleConfig:
    """How F is reduced to F~."""

    #: frames per second kept. 8 fps is the rate our action model (TSM, 8 segments) is trained
    #: on, so a few-second demonstration gives each segment a frame of its own and training and
    #: test clips share one rate (the paper's reason for downsampling). The authors' code
    #: re-encodes at 25 fps; set 25 to follow it.
    target_fps: float = 8.0
    #: mean absolute grey difference (0-255) on a 64-px thumbnail below which a frame counts as
    #: a near-duplicate of the last kept frame and is dropped; 0 disables the check. The mean is
    #: taken per tile of a 4 x 4 grid and the largest tile decides (see ``frame_difference``)
    dedup_threshold: float = 1.0
    #: resize so that the longer side is at most this many pixels; None keeps the size
    max_side: int | None = None

    def __post_init__(self) -> None:
        if not self.target_fps > 0:
            raise ValueError(f"target_fps must be positive, got {self.target_fps}")
        if self.dedup_threshold < 0:
            raise ValueError(f"dedup_threshold must be >= 0, got {self.dedup_threshold}")
        if self.max_side is not None and self.max_side < 1:
            raise ValueError(f"max_side must be positive or None, got {self.max_side}")


def resize_max_side(frame: np.ndarray, max_side: int | None) -> np.ndarray:
    """Shrink ``frame`` (area interpolation) so its longer side is at most ``max_side``."""
    if max_side is None:
        return frame
    h, w = frame.shape[:2]
    longer = max(h, w)
    if longer <= max_side:
        return frame
    scale = max_side / longer
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(frame, size, interpolation=cv2.INTER_AREA)


def grey_thumbnail(frame: np.ndarray, side: int = DEDUP_THUMB_SIDE) -> np.ndarray:
    """A small float32 grey image used to compare frames cheaply."""
    grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    return resize_max_side(grey, side).astype(np.float32)


def frame_difference(thumb_a: np.ndarray, thumb_b: np.ndarray) -> float:
    """Largest per-tile mean absolute difference of two grey thumbnails (0-255).

    A whole-frame mean dilutes a small moving hand in a still scene (a 50-px block moving
    5 px per frame in 640x480 changes the mean by well under one grey level); the per-tile mean
    keeps such motion while sensor noise, already averaged away by the thumbnail, stays low.
    """
    diff = cv2.absdiff(thumb_a, thumb_b)
    grid = (min(DEDUP_GRID, diff.shape[1]), min(DEDUP_GRID, diff.shape[0]))
    return float(cv2.resize(diff, grid, interpolation=cv2.INTER_AREA).max())


class SlotFilter:
    """The resampling half of :func:`downsample` as a predicate on ``(index, timestamp_s)``:
    True for the first frame of each ``1 / target_fps`` slot from the first frame seen.

    Needing no pixels, it lets the decoder skip the colour conversion of the frames F~ drops
    (``video_io.iter_frames(keep=...)``); applied to a stream it already filtered, it passes
    every frame again, so ``downsample`` may run on the filtered stream unchanged.
    """

    def __init__(self, src_fps: float, target_fps: float) -> None:
        if not src_fps > 0:
            raise ValueError(f"src_fps must be positive, got {src_fps}")
        self.target_fps = target_fps
        self.resample = target_fps < src_fps
        # slack against float error in ts * fps (e.g. 14.999999 for slot 15); a tenth of a frame
        self.eps = 0.1 * target_fps / src_fps
        self.t0: float | None = None
        self.last_slot = -1

    def __call__(self, index: int, ts: float) -> bool:
        if self.t0 is None:
            self.t0 = ts
        if not self.resample:
            return True
        slot = math.floor((ts - self.t0) * self.target_fps + self.eps)
        if slot <= self.last_slot:
            return False
        self.last_slot = slot
        return True


def downsample(
    frames: Iterable[tuple[int, float, np.ndarray]],
    src_fps: float,
    config: DownsampleConfig | None = None,
) -> Iterator[tuple[int, float, np.ndarray]]:
    """Yield the kept ``(source index, timestamp_s, frame)`` of F~, streaming.

    Resampling: time is cut into slots of ``1 / target_fps`` seconds from the first frame's
    time stamp, and the first frame of each slot is kept, so any ratio (30 -> 8, 25 -> 10)
    keeps ``floor((n - 1) * target / src) + 1`` of ``n`` evenly timed frames. When
    ``target_fps >= src_fps`` every frame passes. Near-duplicates of the last kept frame are
    then dropped (the first frame is always kept). Frames are resized per ``max_side``.
    """
    config = config or DownsampleConfig()
    keep = SlotFilter(src_fps, config.target_fps)
    last_thumb: np.ndarray | None = None
    for index, ts, frame in frames:
        if not keep(index, ts):
            continue
        if config.dedup_threshold > 0:
            thumb = grey_thumbnail(frame)
            if last_thumb is not None and thumb.shape == last_thumb.shape:
                if frame_difference(thumb, last_thumb) < config.dedup_threshold:
                    continue
            last_thumb = thumb
        yield index, ts, resize_max_side(frame, config.max_side)


def downsample_video(path, src_fps: float, config: DownsampleConfig | None = None
                     ) -> Iterator[tuple[int, float, np.ndarray]]:
    """:func:`downsample` of a video file, decoding in full only the frames resampling keeps
    (the others are grabbed, not converted: 1.4-1.5x faster decoding at 30 -> 8 fps)."""
    from h2r_pipeline.video_understanding.video.video_io import iter_frames

    config = config or DownsampleConfig()
    return downsample(iter_frames(path, keep=SlotFilter(src_fps, config.target_fps)),
                      src_fps, config)


def expected_resampled_count(n_frames: int, src_fps: float, target_fps: float) -> int:
    """How many of ``n_frames`` evenly timed frames resampling keeps (before deduplication)."""
    if n_frames <= 0:
        return 0
    if target_fps >= src_fps:
        return n_frames
    return math.floor((n_frames - 1) * target_fps / src_fps + 0.1 * target_fps / src_fps) + 1
