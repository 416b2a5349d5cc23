"""Detection metrics of the hand-object detectors: VOC average precision (AP@0.5).

Used by the ``detection_ap`` asset (any backend on a batch's keyframes) and by
``hoi_detector_model`` (the learned detector on the test split).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from h2r_pipeline.video_understanding.hoi.detection import (
    Box,
    FrameDetections,
    HandObjectDetector,
    Kind,
    box_iou_matrix,
)


def average_precision(pred: Sequence[FrameDetections] | Mapping[str, Sequence[FrameDetections]],
                      truth: pd.DataFrame, kind: Kind, iou: float = 0.5) -> float:
    """VOC-style average precision (all-point interpolation) of hand or object boxes.

    ``pred`` is one clip's detections, or a mapping video_id -> detections (then ``truth`` needs
    a ``video_id`` column). ``truth`` has rows ``frame_index, kind, x1, y1, x2, y2`` and
    optionally ``visible`` (invisible rows are ignored). Only frames present in ``pred`` count.
    Returns NaN when there is no ground-truth box of that kind.
    """
    clips = dict(pred) if isinstance(pred, Mapping) else {None: pred}
    needed = {"frame_index", "kind", "x1", "y1", "x2", "y2"}
    missing = needed - set(truth.columns)
    if missing:
        raise ValueError(f"ground-truth table lacks columns {sorted(missing)}")
    t = truth[truth["kind"] == kind]
    if "visible" in t.columns:
        t = t[t["visible"].astype(bool)]
    gt: dict[tuple, list[np.ndarray]] = {}
    scored: list[tuple[float, tuple, Box]] = []
    for vid, dets in clips.items():
        tv = t if vid is None else t[t["video_id"] == vid]
        frames = {d.frame_index for d in dets}
        tv = tv[tv["frame_index"].isin(frames)]
        for r in tv.itertuples(index=False):
            gt.setdefault((vid, int(r.frame_index)), []).append(
                np.array([r.x1, r.y1, r.x2, r.y2], float))
        for d in dets:
            for det in d.hands if kind == "hand" else d.objects:
                scored.append((det.score, (vid, d.frame_index), det.box))
    n_gt = sum(len(v) for v in gt.values())
    if n_gt == 0:
        return float("nan")
    used = {k: np.zeros(len(v), bool) for k, v in gt.items()}
    scored.sort(key=lambda x: -x[0])
    tp = np.zeros(len(scored))
    for i, (_, key, box) in enumerate(scored):
        cands = gt.get(key, [])
        if not cands:
            continue
        overlaps = box_iou_matrix([box], cands)[0]
        best_j = int(np.argmax(overlaps))  # the first of equal overlaps, as VOC does
        if overlaps[best_j] >= iou and not used[key][best_j]:
            used[key][best_j] = True
            tp[i] = 1
    ctp = np.cumsum(tp)
    recall = ctp / n_gt
    precision = ctp / np.arange(1, len(scored) + 1)
    # all-point interpolation: area under the monotone precision envelope
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    steps = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


def evaluate_frames(detector: HandObjectDetector,
                    frames: Mapping[str, Sequence[tuple[int, np.ndarray]]],
                    truth: pd.DataFrame, iou: float = 0.5) -> dict[str, float]:
    """AP@``iou`` of hands and objects of a detector run on single frames.

    ``frames`` maps a clip key to ``(frame_index, BGR frame)`` pairs; ``truth`` holds the
    ground-truth rows of those clips with the key in ``video_id``. Returns ``ap50_hand`` and
    ``ap50_object`` (NaN where the truth has no box of that kind).
    """
    dets = {key: detector.detect([f for _, f in items], [i for i, _ in items])
            for key, items in frames.items() if items}
    tag = f"{round(iou * 100):d}"
    return {f"ap{tag}_{kind}": average_precision(dets, truth, kind, iou)
            for kind in ("hand", "object")}
