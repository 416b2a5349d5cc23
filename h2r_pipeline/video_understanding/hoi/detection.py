"""Hand-object interaction (HOI) detection for the Interacted-Objects Understanding Module (Sec. 3.4.1).

The paper runs the keyframes F^ through a hand-object detector (the 100DOH Faster R-CNN of
Shan et al. 2020) that gives hand boxes, object boxes and a contact state, then ROI-pools
backbone features of each box. The 100DOH weights cannot be downloaded here, so detection sits
behind the small :class:`HandObjectDetector` protocol defined here, with one module per backend:

* ``landmark_hoi.LandmarkHOIDetector`` - MediaPipe's pretrained palm and hand-landmark models,
  class-free object proposals, fingertip contact (the default for recorded footage).
* ``hoi_classical.ClassicalHOIDetector`` - offline and weight-free: a table-colour and
  background model of the clip, skin segmentation for hands, colour segmentation for objects,
  connected components, and contact from hand/object masks touching (rendered batches).
* ``hoi_learned.TorchvisionHOIDetector`` - a torchvision Faster R-CNN (classes
  background/hand/object) loaded from a local checkpoint, e.g. one trained on synthetic
  ground-truth boxes with ``hoi_learned.train_hoi_detector``; it also ROI-pools box features.

A user's own detector (e.g. 100DOH run elsewhere) drops in by implementing ``detect(frames,
frame_indices) -> list[FrameDetections]``: nothing downstream depends on the backend. Average
precision of any backend is in ``detection_metrics``.

Boxes are ``(x1, y1, x2, y2)`` float pixels in corner format, x to the right, y down.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import pandas as pd

Box = tuple[float, float, float, float]
Kind = Literal["hand", "object"]


@dataclass
class Detection:
    """One detected region: ``kind`` hand or object, corner-format box in pixels, confidence."""

    kind: Kind
    box: Box
    score: float


@dataclass
class FrameDetections:
    """All detections of one frame; ``contact[i]`` says whether a hand touches ``objects[i]``."""

    frame_index: int
    hands: list[Detection] = field(default_factory=list)
    objects: list[Detection] = field(default_factory=list)
    contact: list[bool] = field(default_factory=list)

    def __post_init__(self) -> None:
        if len(self.contact) != len(self.objects):
            raise ValueError(f"frame {self.frame_index}: {len(self.contact)} contact flags for "
                             f"{len(self.objects)} objects")

    def to_records(self) -> list[dict]:
        """Flat rows (frame_index, kind, x1, y1, x2, y2, score, contact) for a Parquet table."""
        rows = []
        for d in self.hands:
            rows.append({"frame_index": self.frame_index, "kind": "hand", "x1": d.box[0],
                         "y1": d.box[1], "x2": d.box[2], "y2": d.box[3], "score": d.score,
                         "contact": any(self.contact)})
        for d, c in zip(self.objects, self.contact, strict=True):
            rows.append({"frame_index": self.frame_index, "kind": "object", "x1": d.box[0],
                         "y1": d.box[1], "x2": d.box[2], "y2": d.box[3], "score": d.score,
                         "contact": bool(c)})
        return rows


def detections_from_records(rows: pd.DataFrame) -> list[FrameDetections]:
    """Inverse of :meth:`FrameDetections.to_records`, one entry per distinct frame_index (sorted)."""
    out = []
    for fi, g in rows.groupby("frame_index", sort=True):
        hands, objects, contact = [], [], []
        for r in g.itertuples(index=False):
            det = Detection(r.kind, (float(r.x1), float(r.y1), float(r.x2), float(r.y2)),
                            float(r.score))
            if r.kind == "hand":
                hands.append(det)
            else:
                objects.append(det)
                contact.append(bool(r.contact))
        out.append(FrameDetections(int(fi), hands, objects, contact))
    return out


def keyframe_detections(rows: pd.DataFrame, keyframes: pd.DataFrame
                        ) -> dict[str, list[FrameDetections]]:
    """Per video of ``keyframes`` (``video_id``, ``position``, ``frame_index``): its keyframes'
    detections from the record ``rows`` (with ``video_id``) in keyframe order; a keyframe
    without any row gets an empty :class:`FrameDetections`."""
    out = {}
    for video_id, kf in keyframes.groupby("video_id", sort=True):
        found = {d.frame_index: d for d in detections_from_records(
            rows[rows["video_id"] == video_id])}
        out[str(video_id)] = [found.get(int(i), FrameDetections(int(i)))
                              for i in kf.sort_values("position")["frame_index"]]
    return out


class HandObjectDetector(Protocol):
    """What the pipeline needs from a hand-object detector (100DOH or any replacement)."""

    def detect(self, frames: Sequence[np.ndarray],
               frame_indices: Sequence[int]) -> list[FrameDetections]:
        """Detect hands, objects and hand-object contact in BGR uint8 frames of one clip."""
        ...


# --------------------------------------------------------------------------------------------
# box maths


def box_area(box: Sequence[float]) -> float:
    """Area of a corner-format box (0 for degenerate boxes)."""
    return max(0.0, box[2] - box[0]) * max(0.0, box[3] - box[1])


def box_iou_matrix(a: np.ndarray | Sequence[Sequence[float]],
                   b: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """(N, M) IoU of corner-format boxes ``a`` (N, 4) and ``b`` (M, 4) as numpy
    (``torchvision.ops.box_iou``; a pair with no area at all has IoU 0, not NaN)."""
    import torch
    from torchvision.ops import box_iou as tv_box_iou

    ta = torch.as_tensor(np.asarray(a, np.float64).reshape(-1, 4))
    tb = torch.as_tensor(np.asarray(b, np.float64).reshape(-1, 4))
    return np.nan_to_num(tv_box_iou(ta, tb).numpy(), nan=0.0)


def box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two corner-format boxes."""
    return float(box_iou_matrix([a], [b])[0, 0])


def boxes_touch(a: Sequence[float], b: Sequence[float], margin: float = 0.0) -> bool:
    """True when two boxes overlap or their gap is at most ``margin`` pixels."""
    return (a[0] - margin <= b[2] and b[0] - margin <= a[2]
            and a[1] - margin <= b[3] and b[1] - margin <= a[3])


def crop(frame: np.ndarray, box: Sequence[float], pad: float = 0.1) -> np.ndarray:
    """The image region of ``box`` grown by ``pad`` x its size on each side, clipped to the frame."""
    h, w = frame.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    px, py = pad * (x2 - x1), pad * (y2 - y1)
    xa, ya = max(0, int(np.floor(x1 - px))), max(0, int(np.floor(y1 - py)))
    xb, yb = min(w, int(np.ceil(x2 + px))), min(h, int(np.ceil(y2 + py)))
    if xb <= xa or yb <= ya:
        raise ValueError(f"box {tuple(box)} lies outside the {w}x{h} frame or is empty")
    return frame[ya:yb, xa:xb].copy()


def scaled_size(h: int, w: int, s: float) -> tuple[int, int]:
    """(width, height) of an ``h`` x ``w`` image scaled by ``s`` (at least 1 pixel each)."""
    return max(1, round(w * s)), max(1, round(h * s))
