"""The steps of the Interacted-Objects Understanding Module (IOUM, Sec. 3.4.1) of one video.

keyframes F^ -> hand-object detection (:func:`detect_interactions`, with the crops the assets
store: :func:`detect_and_crop`) -> object selection (``object_selection``) -> object naming
(:func:`name_selected`). ``algorithm1`` composes them; the per-batch assets run them one by one
so each is materialised, and the BLEU ablations rerun the composition with another
:class:`IOUMConfig`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar, overload

import cv2
import numpy as np

from h2r_pipeline.video_understanding.hoi.detection import FrameDetections, HandObjectDetector, crop
from h2r_pipeline.video_understanding.objects.object_naming import ObjectNamer, name_candidates
from h2r_pipeline.video_understanding.objects.object_selection import (
    SelectedObject,
    SelectionConfig,
)

Candidates = dict[str, list[tuple[str, float]]]
T = TypeVar("T")


class LazyFrames(Sequence[np.ndarray], Generic[T]):
    """A clip's frames loaded on access from ``items`` (file paths, encoded bytes, ...).

    Detection touches only a few frames of a clip (the background model samples 15, then the
    keyframes), so a long clip never has to sit decoded in memory. The last ``cache`` frames
    read are kept, since crops are cut from the keyframes just detected on.
    """

    def __init__(self, items: Sequence[T], load: Callable[[T], np.ndarray], cache: int = 32):
        self._items = items
        self._load = load
        self._cache: dict[int, np.ndarray] = {}
        self._cache_size = max(0, cache)

    def __len__(self) -> int:
        return len(self._items)

    @overload
    def __getitem__(self, i: int) -> np.ndarray: ...
    @overload
    def __getitem__(self, i: slice) -> list[np.ndarray]: ...

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        n = len(self)
        k = int(i) + n if int(i) < 0 else int(i)
        if not 0 <= k < n:
            raise IndexError(f"frame {i} of a {n}-frame clip")
        frame = self._cache.pop(k, None)
        if frame is None:
            frame = self._load(self._items[k])
        if self._cache_size:
            self._cache[k] = frame  # most recent last
            if len(self._cache) > self._cache_size:
                del self._cache[next(iter(self._cache))]
        return frame


@dataclass(frozen=True)
class IOUMConfig:
    """Switches of the module; the defaults are the paper's full method."""

    #: detect on keyframes only (False: every downsampled frame, the "w/o key frame" ablation)
    use_keyframes: bool = True
    #: object selection settings (``enabled=False``: the "w/o object sel." ablation)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    #: object phrases kept per role for the fusion of Eq. (3)
    name_candidates: int = 3


@dataclass
class VideoObjects:
    """What the IOUM found in one video."""

    detections: list[FrameDetections]
    selected: list[SelectedObject]
    names: Candidates


def detect_interactions(
    detector: HandObjectDetector,
    clip_frames: Sequence[np.ndarray],
    clip_indices: Sequence[int],
    positions: Sequence[int],
) -> list[FrameDetections]:
    """Run the detector on the frames at ``positions`` of a clip.

    Detectors that model the static scene (``fit_background``) see the whole clip first (as a
    sequence: a :class:`LazyFrames` clip is only read where the detector samples it).
    """
    fit = getattr(detector, "fit_background", None)
    if callable(fit):
        fit(clip_frames)
    frames = [clip_frames[p] for p in positions]
    return detector.detect(frames, [int(clip_indices[p]) for p in positions])


def detect_and_crop(detector: HandObjectDetector, clip_frames: Sequence[np.ndarray],
                    clip_indices: Sequence[int], positions: Sequence[int], video_id: str,
                    tmp: Path, folder: Path) -> list[dict]:
    """Detect on the keyframes at ``positions`` and write each box's crop as a PNG into ``tmp``.

    Returns one row per box (``video_id``, ``FrameDetections.to_records`` fields and
    ``crop_path``, the crop's path once ``tmp`` has become ``folder``).
    """
    dets = detect_interactions(detector, clip_frames, clip_indices, positions)
    rows = []
    for det, pos in zip(dets, positions, strict=True):
        for k, rec in enumerate(det.to_records()):
            name = f"{det.frame_index:06d}_{k}_{rec['kind']}.png"
            box = (rec["x1"], rec["y1"], rec["x2"], rec["y2"])
            cv2.imwrite(str(tmp / name), crop(clip_frames[pos], box))
            rows.append({"video_id": video_id, **rec, "crop_path": str(folder / name)})
    return rows


def by_role(roles: Sequence[str], per_crop: Sequence[Sequence[tuple[str, float]]]) -> Candidates:
    """Candidates of each crop gathered under its role (unnamed crops add nothing)."""
    names: Candidates = {}
    for role, cands in zip(roles, per_crop, strict=True):
        names.setdefault(role, []).extend((str(p), float(s)) for p, s in cands if p)
    return names


def name_selected(namer: ObjectNamer, selected: Sequence[SelectedObject], k: int) -> Candidates:
    """Top-``k`` phrases per role for the selected crops (``object_naming.name_candidates``)."""
    if not selected:
        return {}
    roles = [s.role for s in selected]
    return by_role(roles, name_candidates(namer, [s.crop for s in selected], k=k, roles=roles))
