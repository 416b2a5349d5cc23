"""The Object Selection algorithm of the IOUM (Sec. 3.4.1, Fig. 4-5, Eq. 8).

Object boxes from the hand-object detector are tracked across keyframes into centroid
trajectories; each track gets a functional role - *pickable* (set P1: moves with the hand,
lifts) or *placeable* (set P2: stays, receives the object) - and, per role, the instance with
the least blur (variance of the Eq. 8 Laplacian response) and the least hand overlap is kept
for naming.

Image coordinates: x to the right, y down, so "up" in the image is a decreasing y.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from h2r_pipeline.storage.atomic import atomic_write_with
from h2r_pipeline.video_understanding.hoi.detection import (
    Box,
    FrameDetections,
    box_area,
    box_iou,
    box_iou_matrix,
    crop,
)

RoleLabel = Literal["pickable", "placeable", "other"]

#: The 3x3 Laplacian of Eq. (8).
LAPLACIAN_KERNEL = np.array([[0, 1, 0], [1, -4, 1], [0, 1, 0]], dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Eq. (8): blur and hand overlap


def laplacian_response(crop_bgr_or_grey: np.ndarray) -> np.ndarray:
    """B(i, j) of Eq. (8): the 3x3 Laplacian slid over the grey crop (cv2.filter2D, float64)."""
    img = crop_bgr_or_grey
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.size == 0:
        raise ValueError("cannot measure blur of an empty crop")
    # filter2D computes correlation; the kernel is symmetric so this is Eq. (8) exactly
    return cv2.filter2D(img.astype(np.float64), cv2.CV_64F, LAPLACIAN_KERNEL,
                        borderType=cv2.BORDER_REPLICATE)


def blur_score(crop_bgr_or_grey: np.ndarray) -> float:
    """Sharpness of a crop: variance of the Eq. (8) response. *Higher* = sharper.

    "Least blur" in the paper's sense is therefore the *highest* variance.
    """
    return float(laplacian_response(crop_bgr_or_grey).var())


def _union_area_within(box: Box, others: Sequence[Sequence[float]]) -> float:
    """Exact area of the union of ``others`` clipped to ``box`` (coordinate compression)."""
    x1, y1, x2, y2 = box
    clipped = []
    for o in others:
        c = (max(x1, o[0]), max(y1, o[1]), min(x2, o[2]), min(y2, o[3]))
        if c[2] > c[0] and c[3] > c[1]:
            clipped.append(c)
    if not clipped:
        return 0.0
    xs = sorted({v for c in clipped for v in (c[0], c[2])})
    ys = sorted({v for c in clipped for v in (c[1], c[3])})
    area = 0.0
    for xa, xb in zip(xs[:-1], xs[1:], strict=True):
        xm = 0.5 * (xa + xb)
        for ya, yb in zip(ys[:-1], ys[1:], strict=True):
            ym = 0.5 * (ya + yb)
            if any(c[0] <= xm <= c[2] and c[1] <= ym <= c[3] for c in clipped):
                area += (xb - xa) * (yb - ya)
    return area


def hand_overlap(obj_box: Sequence[float], hand_boxes: Sequence[Sequence[float]]) -> float:
    """Fraction of the object's box area covered by the union of the hand boxes, in [0, 1].

    Boxes are corner format (x1, y1, x2, y2); overlapping hands are not double counted.
    """
    a = box_area(obj_box)
    if a <= 0:
        raise ValueError(f"object box {tuple(obj_box)} has no area")
    return min(1.0, _union_area_within(tuple(obj_box), hand_boxes) / a)


# --------------------------------------------------------------------------------------------
# tracking


@dataclass
class Track:
    """One object followed across keyframes: per observation its frame, box, score and contact."""

    track_id: int
    frame_indices: list[int] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    contact: list[bool] = field(default_factory=list)
    #: index of the observation within its FrameDetections.objects
    det_index: list[int] = field(default_factory=list)

    @property
    def centroids(self) -> np.ndarray:
        """(n, 2) centroid trajectory in pixels."""
        b = np.asarray(self.boxes, float).reshape(-1, 4)
        return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], axis=1)

    @property
    def size(self) -> float:
        """Median box diagonal, the track's length scale in pixels."""
        b = np.asarray(self.boxes, float).reshape(-1, 4)
        return float(np.median(np.hypot(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])))

    def __len__(self) -> int:
        return len(self.frame_indices)


@dataclass(frozen=True)
class TrackerConfig:
    """IoU + centroid association, solved as one assignment per keyframe."""

    #: pairs with at least this IoU match at an IoU cost, below every centroid-only pair
    iou_threshold: float = 0.3
    #: other pairs may match when the centroid moved at most this many box diagonals
    max_centroid_jump: float = 2.0
    #: such pairs must also have areas within this ratio
    max_area_ratio: float = 3.0
    #: a track not seen for more than this many keyframes ends
    max_gap: int = 4


#: cost of a pair that may not match (any allowed cost is below 3)
_FORBIDDEN = 1e6


def _centres(b: np.ndarray) -> np.ndarray:
    return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], axis=1)


def _areas(b: np.ndarray) -> np.ndarray:
    """Box areas, at least 1e-6 so that ratios stay finite."""
    return np.maximum(np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None),
                      1e-6)


def association_costs(tracks: Sequence[Track], fd: FrameDetections,
                      cfg: TrackerConfig) -> np.ndarray:
    """(tracks, detections) matching cost: ``1 - IoU`` (< 1) for overlapping pairs, ``1 +``
    the centroid jump in box diagonals (>= 1) for nearby pairs of similar area, else forbidden."""
    cost = np.full((len(tracks), len(fd.objects)), _FORBIDDEN)
    if not len(tracks) or not fd.objects:
        return cost
    last = np.array([t.boxes[-1] for t in tracks], float)
    boxes = np.array([d.box for d in fd.objects], float)
    iou = box_iou_matrix(last, boxes)
    jump = np.linalg.norm(_centres(last)[:, None, :] - _centres(boxes)[None, :, :], axis=2)
    diag = np.maximum(1.0, np.hypot(last[:, 2] - last[:, 0], last[:, 3] - last[:, 1]))[:, None]
    ratio = _areas(last)[:, None] / _areas(boxes)[None, :]
    ratio = np.maximum(ratio, 1 / ratio)
    near = (jump / diag <= cfg.max_centroid_jump) & (ratio <= cfg.max_area_ratio)
    cost[near] = 1.0 + (jump / diag)[near]
    overlapping = iou >= cfg.iou_threshold
    cost[overlapping] = 1.0 - iou[overlapping]
    return cost


def track_objects(dets: Sequence[FrameDetections],
                  config: TrackerConfig | None = None) -> list[Track]:
    """Associate object boxes of consecutive keyframes into tracks: per keyframe the assignment
    of least total cost (``scipy.optimize.linear_sum_assignment`` over
    :func:`association_costs`); unmatched detections start new tracks."""
    cfg = config or TrackerConfig()
    tracks: list[Track] = []
    last_seen: dict[int, int] = {}
    for step, fd in enumerate(dets):
        active = [t for t in tracks if step - last_seen[t.track_id] <= cfg.max_gap]
        cost = association_costs(active, fd, cfg)
        used_d = set()
        for ti, di in zip(*linear_sum_assignment(cost), strict=True):
            if cost[ti, di] >= _FORBIDDEN:
                continue
            used_d.add(int(di))
            _append(active[ti], fd, int(di))
            last_seen[active[ti].track_id] = step
        for di in range(len(fd.objects)):
            if di not in used_d:
                t = Track(len(tracks))
                _append(t, fd, di)
                tracks.append(t)
                last_seen[t.track_id] = step
    return tracks


def _append(t: Track, fd: FrameDetections, di: int) -> None:
    d = fd.objects[di]
    t.frame_indices.append(fd.frame_index)
    t.boxes.append(tuple(float(v) for v in d.box))
    t.scores.append(float(d.score))
    t.contact.append(bool(fd.contact[di]))
    t.det_index.append(di)


# --------------------------------------------------------------------------------------------
# roles


@dataclass(frozen=True)
class RoleConfig:
    """Thresholds of the pickable / placeable classification (Fig. 5)."""

    #: a track whose centroid strays more than this many box diagonals from its start moved
    move_threshold: float = 0.5
    #: tracks seen in fewer keyframes than this are noise (role "other")
    min_observations: int = 2
    #: weight of the hand-contact fraction in the pickable score
    contact_weight: float = 1.0
    #: weight of upward motion (lift, in box diagonals) in the pickable score
    lift_weight: float = 0.5
    #: choose the pickable among the tracks the hand touched whenever there are any (False:
    #: the paper's order, motion first)
    contact_first: bool = True
    #: when no track moved and none was touched, the pickable is the track whose box came
    #: nearest the hand's, if the gap was at most this many of its box diagonals (None: no
    #: pickable then, the paper's rule). A push or a reach whose contact fell between keyframes
    #: otherwise gives no command at all
    near_hand: float | None = 1.0


def track_motion(t: Track) -> dict[str, float]:
    """Motion features of a track: displacement and lift in box diagonals, contact fraction."""
    c = t.centroids
    s = max(1.0, t.size)
    disp = float(np.max(np.hypot(c[:, 0] - c[0, 0], c[:, 1] - c[0, 1]))) / s
    lift = float(max(0.0, c[0, 1] - c[:, 1].min())) / s
    b = np.asarray(t.boxes, float)
    areas = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    shrink = float(max(0.0, 1.0 - areas.min() / max(areas[0], 1e-6)))
    return {"displacement": disp, "lift": lift, "shrink": shrink,
            "contact": float(np.mean(t.contact)) if len(t) else 0.0}


def box_gap(a: Box, b: Box) -> float:
    """Distance in pixels between two boxes' nearest points (0 when they overlap)."""
    dx = max(0.0, max(a[0], b[0]) - min(a[2], b[2]))
    dy = max(0.0, max(a[1], b[1]) - min(a[3], b[3]))
    return float(np.hypot(dx, dy))


def hand_gaps(tracks: Sequence[Track], detections: Sequence[FrameDetections]
              ) -> dict[int, float]:
    """Per track, the least gap between its box and a hand box of the same keyframe, in its
    box diagonals (inf when no hand shared a keyframe with it)."""
    hands = {d.frame_index: [h.box for h in d.hands] for d in detections}
    out = {}
    for t in tracks:
        gaps = [box_gap(b, h) for fi, b in zip(t.frame_indices, t.boxes, strict=True)
                for h in hands.get(fi, [])]
        out[t.track_id] = min(gaps) / max(1.0, t.size) if gaps else float("inf")
    return out


def classify_roles(tracks: Sequence[Track], config: RoleConfig | None = None,
                   gaps: Mapping[int, float] | None = None) -> dict[int, RoleLabel]:
    """Give each track a role: one pickable, at most one placeable, the rest "other".

    Pickable (P1): the track that moves with the hand - largest displacement + lift
    (a pickable's box moves up or shrinks) + hand contact. With ``contact_first`` and any track
    the hand touched, it is the touched track that moved and was touched most (then by that
    score); when nothing touched moved (a reach), the track most in contact with the hand.
    When nothing moved or was touched, the track nearest the hand (``gaps``, from
    :func:`hand_gaps`) within ``near_hand`` box diagonals.
    Placeable (P2): among the still tracks, the one the pickable ends (or starts, for take-out)
    nearest to, in units of its size; ties go to the lower box in the image (with two object
    boxes the lower one is the place).
    """
    cfg = config or RoleConfig()
    roles: dict[int, RoleLabel] = {t.track_id: "other" for t in tracks}
    cands = [t for t in tracks if len(t) >= cfg.min_observations]
    if not cands:
        cands = list(tracks)
    if not cands:
        return roles
    feats = {t.track_id: track_motion(t) for t in cands}
    moved = [t for t in cands if feats[t.track_id]["displacement"] > cfg.move_threshold]

    def pick_score(t: Track) -> float:
        f = feats[t.track_id]
        return (f["displacement"] + cfg.lift_weight * max(f["lift"], f["shrink"])
                + cfg.contact_weight * f["contact"])

    touched = [t for t in cands if feats[t.track_id]["contact"] > 0]
    if cfg.contact_first and touched:
        # the pickable is in the hand's contact region: of the tracks the hand touched, one
        # that moved, the most touched, then the best pick score. Motion alone misleads on
        # real footage: a small proposal that jitters or is mis-associated (a border strip,
        # a shadow) moves more box diagonals than the held object
        pickable = max(touched, key=lambda t: (t in moved, feats[t.track_id]["contact"],
                                               pick_score(t)))
    elif moved:
        pickable = max(moved, key=pick_score)
    elif touched:
        pickable = max(touched, key=lambda t: (feats[t.track_id]["contact"], pick_score(t)))
    else:
        near = [t for t in cands if cfg.near_hand is not None and gaps is not None
                and gaps.get(t.track_id, float("inf")) <= cfg.near_hand]
        if not near:
            return roles
        pickable = min(near, key=lambda t: (gaps[t.track_id], -pick_score(t)))
    roles[pickable.track_id] = "pickable"
    still = [t for t in cands if t is not pickable
             and feats[t.track_id]["displacement"] <= cfg.move_threshold]
    if still:
        ends = pickable.centroids[[0, -1]]

        def place_cost(t: Track) -> tuple[float, float]:
            b = np.asarray(t.boxes, float)
            cx, cy = (b[:, 0] + b[:, 2]).mean() / 2, (b[:, 1] + b[:, 3]).mean() / 2
            d = float(np.min(np.hypot(ends[:, 0] - cx, ends[:, 1] - cy))) / max(1.0, t.size)
            return (round(d, 1), -float(b[:, 3].mean()))

        roles[min(still, key=place_cost).track_id] = "placeable"
    return roles


# --------------------------------------------------------------------------------------------
# selection


@dataclass(frozen=True)
class SelectionConfig:
    """Object selection settings; ``enabled=False`` is the "w/o object selection" ablation."""

    enabled: bool = True
    #: weights of the combined instance cost: blur_weight * (1 - sharpness / max sharpness of the
    #: track) + overlap_weight * hand overlap + clutter_weight * fraction of the box covered by
    #: other objects' boxes (our addition: a block resting in a bowl is a poor view of either);
    #: the instance with the lowest cost is kept
    blur_weight: float = 1.0
    overlap_weight: float = 1.0
    clutter_weight: float = 1.0
    #: padding of the saved crop, as a fraction of the box size
    crop_pad: float = 0.1
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    roles: RoleConfig = field(default_factory=RoleConfig)


@dataclass
class SelectedObject:
    """The chosen instance of one role: where it is, its blur and overlap, and its image crop.

    ``blur`` is the Laplacian variance (higher = sharper); ``overlap`` the hand-covered fraction;
    ``score`` = 1 - combined cost / (sum of the cost weights), in [0, 1], higher = better.
    """

    role: Literal["pickable", "placeable"]
    track_id: int
    frame_index: int
    box: Box
    blur: float
    overlap: float
    score: float
    crop: np.ndarray = field(repr=False)


def select_objects(frames: Sequence[np.ndarray], detections: Sequence[FrameDetections],
                   config: SelectionConfig | None = None) -> list[SelectedObject]:
    """Pick the best instance of the pickable and the placeable object of a clip.

    ``frames[i]`` is the BGR frame of ``detections[i]``. Returns at most one object per role,
    pickable first; empty when nothing was detected.
    """
    cfg = config or SelectionConfig()
    if len(frames) != len(detections):
        raise ValueError(f"{len(frames)} frames but {len(detections)} detection entries")
    by_frame = {d.frame_index: (f, d) for f, d in zip(frames, detections, strict=True)}
    if not cfg.enabled:
        return _first_detected(by_frame, detections, cfg)
    tracks = track_objects(detections, cfg.tracker)
    roles = classify_roles(tracks, cfg.roles, hand_gaps(tracks, detections))
    out = []
    for role in ("pickable", "placeable"):
        for t in tracks:
            if roles[t.track_id] == role:
                out.append(_best_instance(t, role, by_frame, cfg))
    return out


#: the columns of :func:`selection_table`
SELECTED_COLUMNS = ["video_id", "role", "track_id", "frame_index", "x1", "y1", "x2", "y2", "blur",
                    "overlap", "score", "crop_path"]


def selection_table(detections: Mapping[str, Sequence[FrameDetections]], keyframes: pd.DataFrame,
                    read: Callable[[str], np.ndarray], config: SelectionConfig,
                    out_dir: Path) -> pd.DataFrame:
    """:func:`select_objects` for every video of a batch: one row per chosen object, its crop
    written atomically to ``out_dir/<video>_<role>.png``. ``detections`` are each video's keyframe
    detections in keyframe order, ``keyframes`` the rows (``video_id``, ``position``,
    ``path``) whose images ``read`` loads."""
    rows = []
    for video_id, kf in keyframes.groupby("video_id", sort=True):
        frames = [read(p) for p in kf.sort_values("position")["path"]]
        for s in select_objects(frames, detections[str(video_id)], config):
            out = out_dir / f"{video_id}_{s.role}.png"
            atomic_write_with(out, lambda tmp, img=s.crop: cv2.imwrite(str(tmp), img))
            rows.append({"video_id": str(video_id), "role": s.role, "track_id": s.track_id,
                         "frame_index": s.frame_index, "x1": s.box[0], "y1": s.box[1],
                         "x2": s.box[2], "y2": s.box[3], "blur": s.blur, "overlap": s.overlap,
                         "score": s.score, "crop_path": str(out)})
    return pd.DataFrame(rows, columns=SELECTED_COLUMNS)


def _best_instance(t: Track, role, by_frame, cfg: SelectionConfig) -> SelectedObject:
    cands = []
    for fi, box, di in zip(t.frame_indices, t.boxes, t.det_index, strict=True):
        frame, fd = by_frame[fi]
        sharp = blur_score(crop(frame, box, pad=cfg.crop_pad))
        others = [o.box for k, o in enumerate(fd.objects) if k != di]
        cands.append((fi, box, sharp, hand_overlap(box, [h.box for h in fd.hands]),
                      hand_overlap(box, others)))
    top = max(c[2] for c in cands) or 1.0
    wsum = cfg.blur_weight + cfg.overlap_weight + cfg.clutter_weight or 1.0

    def cost(c) -> float:
        return (cfg.blur_weight * (1.0 - c[2] / top) + cfg.overlap_weight * c[3]
                + cfg.clutter_weight * c[4])

    best = min(cands, key=cost)
    fi, box, blur, ov, _ = best
    c = crop(by_frame[fi][0], box, pad=cfg.crop_pad)
    return SelectedObject(role, t.track_id, fi, box, blur, ov, 1.0 - cost(best) / wsum, c)


def _first_detected(by_frame, detections: Sequence[FrameDetections],
                    cfg: SelectionConfig) -> list[SelectedObject]:
    """Ablation: the first detected object is the pickable, the next distinct one the placeable."""
    out: list[SelectedObject] = []
    for fd in detections:
        frame, _ = by_frame[fd.frame_index]
        for det in fd.objects:
            if out and (box_iou(out[0].box, det.box) > 0.3 or out[0].frame_index != fd.frame_index
                        and _same_place(out[0].box, det.box)):
                continue
            c = crop(frame, det.box, pad=cfg.crop_pad)
            role = "pickable" if not out else "placeable"
            out.append(SelectedObject(role, -1, fd.frame_index, det.box,
                                      blur_score(c),
                                      hand_overlap(det.box, [h.box for h in fd.hands]),
                                      float(det.score), c))
            if len(out) == 2:
                return out
    return out


def _same_place(a: Box, b: Box) -> bool:
    ca = ((a[0] + a[2]) / 2, (a[1] + a[3]) / 2)
    cb = ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)
    return bool(np.hypot(ca[0] - cb[0], ca[1] - cb[1]) < 0.5 * np.hypot(a[2] - a[0], a[3] - a[1]))
