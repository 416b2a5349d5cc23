"""Keyframe extraction, Eq. (1): F^ = T_G(f_s(f_t(F~))) (Sec. 3.1, Fig. 2a).

The reduced sequence F~ is scored frame by frame: T_G turns each frame grey (and blurs it, as
the authors' code does), f_s subtracts consecutive frames, and f_t keeps only changes above a
grey-level threshold; a frame's score is the fraction of pixels that changed. Keyframes F^ are
the peaks of that score after a slow degree-2 trend is removed (the authors keep peaks above
half the range). Eq. (1) writes the operators outside-in; we apply them in the order the text
describes them: grey, subtract, threshold.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.signal import find_peaks

from h2r_pipeline.video_understanding.video.frames import (
    DownsampleConfig,
    downsample_video,
    resize_max_side,
)


@dataclass
class KeyframeConfig:
    """Parameters of Eq. (1) and of peak picking."""

    #: False skips selection and keeps every frame of F~ (the "w/o key frame" rows of the BLEU tables)
    enabled: bool = True
    #: side of the Gaussian kernel applied after T_G (odd; 1 disables blurring)
    blur_ksize: int = 5
    #: f_t: grey-level difference (0-255) above which a pixel counts as changed
    pixel_threshold: int = 25
    #: keep peaks above this fraction of the detrended score range (the authors use 0.5)
    peak_fraction: float = 0.5
    #: smallest distance, in positions of F~, between two keyframes
    min_gap: int = 2
    #: keep at most this many keyframes (the highest peaks); None keeps all
    max_keyframes: int | None = 16
    #: at least this many keyframes when F~ has that many frames: evenly spaced frames fill in
    #: after the peaks. A real clip whose change is one burst (a hand sweeping past a
    #: hand-held camera) has one peak, and one keyframe is too few to find the hand in
    #: (the paper leaves this open; 0 keeps the peaks only)
    min_keyframes: int = 4
    #: also keep the first and last frame of F~ (not counted against max_keyframes)
    include_first_last: bool = False
    #: scores are computed on a grey image whose longer side is at most this (for speed)
    thumb_side: int = 320

    def __post_init__(self) -> None:
        if self.blur_ksize < 1 or self.blur_ksize % 2 == 0:
            raise ValueError(f"blur_ksize must be a positive odd number, got {self.blur_ksize}")
        if not 0 <= self.pixel_threshold < 255:
            raise ValueError(f"pixel_threshold must be in [0, 255), got {self.pixel_threshold}")
        if not 0.0 <= self.peak_fraction <= 1.0:
            raise ValueError(f"peak_fraction must be in [0, 1], got {self.peak_fraction}")
        if self.min_gap < 1:
            raise ValueError(f"min_gap must be >= 1, got {self.min_gap}")
        if self.max_keyframes is not None and self.max_keyframes < 1:
            raise ValueError(f"max_keyframes must be >= 1 or None, got {self.max_keyframes}")
        if self.min_keyframes < 0:
            raise ValueError(f"min_keyframes must be >= 0, got {self.min_keyframes}")
        if self.thumb_side < 8:
            raise ValueError(f"thumb_side must be >= 8, got {self.thumb_side}")


@dataclass(frozen=True)
class Keyframe:
    """One frame of F^: its position in F~, its index in the source video, time and score."""

    position: int
    frame_index: int
    timestamp: float
    score: float


def _grey_blurred(frame: np.ndarray, config: KeyframeConfig) -> np.ndarray:
    """T_G plus the Gaussian blur that keeps sensor noise out of f_s."""
    grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    grey = resize_max_side(grey, config.thumb_side)
    if config.blur_ksize > 1:
        grey = cv2.GaussianBlur(grey, (config.blur_ksize, config.blur_ksize), 0)
    return grey


def frame_change_scores(frames: Iterable[np.ndarray],
                        config: KeyframeConfig | None = None) -> np.ndarray:
    """Per-frame score of Eq. (1): fraction of pixels whose blurred grey level changed by more
    than ``pixel_threshold`` since the previous frame; the first frame scores 0.

    Streams: only the previous grey frame is held. Returns float64 of shape (len(frames),).
    """
    config = config or KeyframeConfig()
    scores: list[float] = []
    previous: np.ndarray | None = None
    for frame in frames:
        grey = _grey_blurred(np.asarray(frame), config)
        if previous is None or previous.shape != grey.shape:
            scores.append(0.0)
        else:
            diff = cv2.absdiff(grey, previous)  # f_s
            changed = np.count_nonzero(diff > config.pixel_threshold)  # f_t
            scores.append(changed / diff.size)
        previous = grey
    return np.asarray(scores, dtype=np.float64)


def detrend(scores: np.ndarray) -> np.ndarray:
    """Scores minus a least-squares degree-2 polynomial over their positions.

    The slow trend (camera drift, lighting) is removed so that only bursts of change stand out.
    Position 0 is left out of the fit, since its 0 is a convention rather than a measurement.
    """
    n = len(scores)
    x = np.arange(n, dtype=np.float64)
    fit_from = 1 if n > 3 else 0
    degree = min(2, n - fit_from - 1)
    if degree < 0:
        return scores.astype(np.float64)
    xs = x[fit_from:] / max(n - 1, 1)
    coeffs = np.polyfit(xs, scores[fit_from:], degree)
    return scores - np.polyval(coeffs, x / max(n - 1, 1))


def select_keyframes(scores: np.ndarray, config: KeyframeConfig | None = None) -> list[int]:
    """Positions (into F~) of the keyframes F^, in increasing order.

    Peaks are local maxima of the detrended score above ``peak_fraction`` of its range, with
    a positive raw score; the highest are taken first, each at least ``min_gap`` positions from
    those already taken, up to ``max_keyframes``. If no peak qualifies but something moved,
    the frame of largest change is returned, so a video with any motion has a keyframe; a
    sequence without any change yields its middle frame. Evenly spaced frames then fill up to
    ``min_keyframes``. Every non-empty sequence thus has a keyframe, which object detection
    downstream needs. With ``enabled=False`` every position is returned.
    """
    config = config or KeyframeConfig()
    scores = np.asarray(scores, dtype=np.float64)
    n = len(scores)
    if not config.enabled:
        return list(range(n))
    if n == 0:
        return []
    chosen: list[int] = []
    if np.any(scores > 0):
        residual = detrend(scores)
        if n > 1:
            # position 0 scores 0 by convention, not by measurement: outside the range and
            # never a neighbour that hides a peak at position 1
            residual[0] = -np.inf
        measured = residual[1:] if n > 1 else residual
        lo, hi = float(measured.min()), float(measured.max())
        level = lo + config.peak_fraction * (hi - lo)
        # local maxima at or above the level; the last position may be one (-inf beyond it)
        peaks, _ = find_peaks(np.append(residual, -np.inf), height=level)
        candidates = peaks[scores[peaks] > 0]
        # highest first; ties go to the earlier frame
        for pos in sorted(candidates.tolist(), key=lambda p: (-residual[p], p)):
            if all(abs(pos - q) >= config.min_gap for q in chosen):
                chosen.append(pos)
                if config.max_keyframes is not None and len(chosen) >= config.max_keyframes:
                    break
        if not chosen:
            chosen = [int(np.argmax(scores))]
    else:
        chosen = [n // 2]  # nothing moved: any frame shows the scene; take the middle one
    chosen = _fill_evenly(chosen, n, config)
    if config.include_first_last:
        chosen.extend([0, n - 1])
    return sorted(set(chosen))


def _fill_evenly(chosen: list[int], n: int, config: KeyframeConfig) -> list[int]:
    """``chosen`` plus evenly spaced positions of F~ (each at least ``min_gap`` from the rest,
    where there is room) until there are ``min_keyframes``."""
    want = min(config.min_keyframes, n)
    if len(chosen) >= want:
        return chosen
    out = list(chosen)
    grid = np.linspace(0, n - 1, want + 2)[1:-1].round().astype(int).tolist()
    for gap in (config.min_gap, 1):
        for pos in grid + list(range(n)):
            if len(out) >= want:
                return out
            if all(abs(pos - q) >= gap for q in out):
                out.append(int(pos))
    return out


def extract_keyframes(frames: Iterable[tuple[int, float, np.ndarray]],
                      config: KeyframeConfig | None = None) -> list[Keyframe]:
    """Score a stream of ``(frame index, timestamp_s, frame)`` (F~) and return its keyframes F^.

    Only the previous frame is held; use ``pick_frames`` to fetch the keyframes' images from a
    second pass over the same sequence.
    """
    config = config or KeyframeConfig()
    indices: list[int] = []
    stamps: list[float] = []

    def images() -> Iterator[np.ndarray]:
        for index, ts, frame in frames:
            indices.append(int(index))
            stamps.append(float(ts))
            yield frame

    scores = frame_change_scores(images(), config)
    return [Keyframe(position=p, frame_index=indices[p], timestamp=stamps[p], score=float(scores[p]))
            for p in select_keyframes(scores, config)]


def clip_with_keyframes(video_path: str | Path, down: DownsampleConfig | None = None,
                        config: KeyframeConfig | None = None
                        ) -> tuple[list[np.ndarray], list[int], list[int]]:
    """F~ of one video held in memory and its keyframes, as the chain makes them: the reduced
    frames, their source frame indices, and the keyframes' positions among the frames (the
    middle frame when there are none). For one-clip runs (benchmarks, a clip at a time)."""
    from h2r_pipeline.video_understanding.video.video_io import probe_video

    fps = probe_video(video_path).fps
    frames: list[np.ndarray] = []
    indices: list[int] = []

    def kept() -> Iterator[tuple[int, float, np.ndarray]]:
        for index, ts, frame in downsample_video(video_path, fps, down or DownsampleConfig()):
            frames.append(frame)
            indices.append(int(index))
            yield index, ts, frame

    positions = [k.position for k in extract_keyframes(kept(), config)]
    return frames, indices, positions or [len(frames) // 2]


def pick_frames(frames: Iterable[tuple[int, float, np.ndarray]],
                keyframes: Sequence[Keyframe]) -> Iterator[tuple[Keyframe, np.ndarray]]:
    """Yield ``(keyframe, image)`` from a pass over the same sequence the keyframes came from."""
    wanted = {k.position: k for k in keyframes}
    if not wanted:
        return
    last = max(wanted)
    for position, (_, _, frame) in enumerate(frames):
        if position in wanted:
            yield wanted[position], frame
        if position >= last:
            return


#: the columns of :func:`write_keyframes`' rows (the ``keyframes`` asset's table)
KEYFRAME_COLUMNS = ["video_id", "position", "frame_index", "timestamp", "score", "path",
                    "clip_frame_path"]


def write_keyframes(video_id: str, clip: pd.DataFrame, config: KeyframeConfig, tmp: Path,
                    folder: Path, read: Callable[[str], np.ndarray]) -> list[dict]:
    """Extract one video's keyframes F^ from its clip F~ and write each as a PNG into ``tmp``.

    ``clip`` has ``frame_index``, ``timestamp`` and ``path`` (a frame image ``read`` loads);
    the rows name each keyframe's PNG by its path once ``tmp`` has become ``folder``.
    """
    clip = clip.sort_values("frame_index")
    seq = [(int(r.frame_index), float(r.timestamp), read(r.path)) for r in clip.itertuples()]
    rows = []
    for k in extract_keyframes(seq, config):
        name = f"{k.frame_index:06d}.png"
        cv2.imwrite(str(tmp / name), seq[k.position][2])
        rows.append({"video_id": video_id, "position": int(k.position),
                     "frame_index": int(k.frame_index), "timestamp": float(k.timestamp),
                     "score": float(k.score), "path": str(folder / name),
                     "clip_frame_path": str(clip.iloc[k.position]["path"])})
    return rows
