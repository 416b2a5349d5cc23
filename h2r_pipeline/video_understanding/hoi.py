"""Hand-object interaction (HOI) detection for the Interacted-Objects Understanding Module (Sec. 3.4.1).

The paper runs the keyframes F^ through a hand-object detector (the 100DOH Faster R-CNN of
Shan et al. 2020) that gives hand boxes, object boxes and a contact state, then ROI-pools
backbone features of each box. The 100DOH weights cannot be downloaded here, so detection sits
behind the small :class:`HandObjectDetector` protocol with two backends:

* :class:`ClassicalHOIDetector` - the embedded default, offline and weight-free: a table-colour
  and background model of the clip, skin segmentation for hands, colour segmentation for objects,
  connected components, and contact from hand/object masks touching.
* :class:`TorchvisionHOIDetector` - a torchvision Faster R-CNN (classes background/hand/object)
  loaded from a local checkpoint, e.g. one trained on synthetic ground-truth boxes with
  :func:`train_hoi_detector`.

A user's own detector (e.g. 100DOH run elsewhere) drops in by implementing ``detect(frames,
frame_indices) -> list[FrameDetections]``: nothing downstream depends on the backend.

Boxes are ``(x1, y1, x2, y2)`` float pixels in corner format, x to the right, y down.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import cv2
import numpy as np
import pandas as pd

from h2r_pipeline.storage.atomic import atomic_torch_save
from h2r_pipeline.vocabulary import COLOURS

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


def box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two corner-format boxes."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    inter = max(0.0, iw) * max(0.0, ih)
    union = box_area(a) + box_area(b) - inter
    return inter / union if union > 0 else 0.0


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


# --------------------------------------------------------------------------------------------
# classical backend


@dataclass(frozen=True)
class ClassicalHOIConfig:
    """Settings of the weight-free detector; pixel sizes refer to the working resolution."""

    #: longest image side the segmentation works at (boxes are scaled back to full size)
    work_size: int = 192
    #: YCrCb skin range, (Y, Cr, Cb) low and high; covers the synthetic hand and common real skin
    skin_low: tuple[int, int, int] = (40, 136, 85)
    skin_high: tuple[int, int, int] = (250, 176, 128)
    #: weight of the lightness difference in all Lab distances (shading changes L most)
    lightness_weight: float = 0.5
    #: a background pixel within this distance of a dominant colour belongs to that surface
    surface_distance: float = 14.0
    #: a surface (table, floor, wall) region covers at least this fraction of the image
    surface_min_area: float = 0.04
    #: at most this many dominant surface colours are looked for
    max_surfaces: int = 5
    #: distance above which a pixel differs from the empty-table ("clean plate") image
    table_distance: float = 16.0
    #: distance above which a pixel differs from the clip's median background (it moved)
    motion_distance: float = 16.0
    #: smallest object and hand areas as a fraction of the working image area
    min_object_area: float = 0.001
    min_hand_area: float = 0.004
    #: touching components with hue angles closer than this (degrees; both chromatic) or
    #: lightness closer than ``merge_lightness`` (both achromatic) are one object
    merge_hue: float = 25.0
    merge_lightness: float = 25.0
    #: chroma (Lab a,b radius) below which a colour counts as achromatic
    achromatic_chroma: float = 12.0
    #: a moving component reaching the image border and this large is an arm (fraction)
    arm_area: float = 0.03
    #: holes in the hand mask smaller than this (fraction of the image) are filled
    hole_area: float = 0.004
    #: dilation (working pixels) of the hand mask when testing contact
    contact_margin: int = 2
    #: frames used for the median background
    background_frames: int = 15


#: Reference colours for segmenting object pixels: the vocabulary's basic colour terms + grey.
_REFERENCE_RGB = {**COLOURS, "grey": (0.5, 0.5, 0.5)}


def _lab(rgb01: Sequence[float]) -> np.ndarray:
    px = np.array([[[rgb01[2], rgb01[1], rgb01[0]]]], dtype=np.float32)  # BGR in [0, 1]
    return cv2.cvtColor(px, cv2.COLOR_BGR2Lab)[0, 0]


_REFERENCE_LAB = np.stack([_lab(c) for c in _REFERENCE_RGB.values()])


def _to_lab(img_bgr: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img_bgr.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab)


def _work_shape(h: int, w: int, s: float) -> tuple[int, int]:
    """(width, height) of the working image for scale ``s``."""
    return max(1, round(w * s)), max(1, round(h * s))


def _weighted_distance(lab: np.ndarray, ref: np.ndarray, wl: float) -> np.ndarray:
    d = np.subtract(lab, ref, dtype=np.float32)
    d *= np.array([wl, 1.0, 1.0], np.float32)
    return np.sqrt(np.einsum("...c,...c->...", d, d))


def _nearest_reference(lab_px: np.ndarray, refs: np.ndarray, wl: float) -> np.ndarray:
    """Index of the nearest reference colour of each Lab pixel (N, 3) under the weighted
    distance; callers pass only the pixels they label (object pixels are a small part)."""
    wv = np.array([wl, 1.0, 1.0], np.float32)
    d = (lab_px.astype(np.float32)[:, None, :] - refs[None, :, :].astype(np.float32)) * wv
    return np.argmin(np.einsum("nrc,nrc->nr", d, d), axis=1)


_K3 = np.ones((3, 3), np.uint8)


def _components(mask: np.ndarray, min_area: float) -> list[np.ndarray]:
    n, lbl, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return [lbl == k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_area]


def _fill_holes(mask: np.ndarray, max_area: float) -> np.ndarray:
    """Fill enclosed holes of a mask up to ``max_area`` pixels (shading spots in a palm)."""
    inv = (~mask).astype(np.uint8)
    n, lbl, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    out = mask.copy()
    for k in range(1, n):
        x, y, w, h, a = stats[k]
        inner = x > 0 and y > 0 and x + w < mask.shape[1] and y + h < mask.shape[0]
        if inner and a <= max_area:
            out |= lbl == k
    return out


def _touches_border(m: np.ndarray) -> bool:
    return bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())


class ClassicalHOIDetector:
    """Weight-free hand-object detector for fixed-camera table-top clips.

    1. Background: the per-pixel median of the clip (``fit_background``).
    2. Surfaces: the dominant colours of the background whose regions are large (table,
       floor, wall); what is left inside them are static objects. Inpainting those islands
       gives a "clean plate", the empty scene.
    3. Hands: skin-coloured (YCrCb) pixels that moved (differ from the background) and differ
       from the clean plate, in components of at least ``min_hand_area``; a moving component
       that touches the hand and the image border is its forearm (sleeve) and joins the hand.
    4. Objects: pixels that differ from the clean plate and are not hand, labelled by their
       nearest basic colour, connected components per colour; touching components of similar
       hue (shading splits one object) are merged.
    5. Contact: an object component touches the hand mask dilated by ``contact_margin``.
    """

    def __init__(self, config: ClassicalHOIConfig | None = None) -> None:
        self.config = config or ClassicalHOIConfig()
        self._background: np.ndarray | None = None  # Lab at working size
        self._clean: np.ndarray | None = None  # Lab of the empty scene at working size
        self._scale = 1.0

    # ----------------------------------------------------------------------------------------
    def _work(self, frame: np.ndarray) -> np.ndarray:
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"expected a BGR uint8 HxWx3 frame, got {frame.dtype} {frame.shape}")
        h, w = frame.shape[:2]
        s = min(1.0, self.config.work_size / max(h, w))
        self._scale = s
        if s == 1.0:
            return frame
        if s <= 0.5 and h % 2 == 0 and w % 2 == 0:
            # an exact 2x2 box average first: cv2's integer-factor path is ~3x faster than one
            # INTER_AREA step of a fractional factor, and the result is the same kind of average
            frame = cv2.resize(frame, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        return cv2.resize(frame, _work_shape(h, w, s), interpolation=cv2.INTER_AREA)

    def fit_background(self, frames: Sequence[np.ndarray]) -> ClassicalHOIDetector:
        """Fit the background (per-pixel median) and the clean plate from frames of one clip."""
        if len(frames) == 0:
            raise ValueError("fit_background needs at least one frame")
        n = self.config.background_frames
        idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
        small = np.stack([self._work(frames[i]) for i in idx])
        med = np.median(small, axis=0).astype(np.uint8)
        self._background = _to_lab(med)
        surface = self._surfaces(self._background)
        islands = cv2.dilate((~surface).astype(np.uint8), _K3, iterations=2)
        clean = cv2.inpaint(med, islands, 5, cv2.INPAINT_TELEA) if islands.any() else med
        self._clean = _to_lab(clean)
        return self

    def _surfaces(self, lab: np.ndarray) -> np.ndarray:
        """Mask of large regions of the background's dominant colours."""
        cfg = self.config
        h, w = lab.shape[:2]
        area = h * w
        remaining = np.ones((h, w), bool)
        surface = np.zeros((h, w), bool)
        scale = np.array([8.0 / cfg.lightness_weight, 6.0, 6.0])
        for _ in range(cfg.max_surfaces):
            px = lab[remaining]
            if len(px) < cfg.surface_min_area * area:
                break
            q = np.floor(px / scale).astype(np.int64)
            # one integer per (L, a, b) bin, ordered like the rows (a 1-D unique is ~10x faster
            # than np.unique(axis=0) and picks the same most common bin)
            q -= q.min(axis=0)
            span = q.max(axis=0) + 1
            key = (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]
            _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
            centre = px[inv == counts.argmax()].mean(axis=0)
            close = (_weighted_distance(lab, centre, cfg.lightness_weight)
                     < cfg.surface_distance) & remaining
            for m in _components(close, 0.005 * area):
                ys, xs = np.nonzero(m)
                spans = (xs.max() - xs.min() + 1) / w >= 0.5 or (ys.max() - ys.min() + 1) / h >= 0.5
                # big regions, and bands along the border (a strip of floor or wall)
                if m.sum() >= cfg.surface_min_area * area or (_touches_border(m) and spans):
                    surface |= m
            remaining &= ~close
        return surface

    # ----------------------------------------------------------------------------------------
    def detect(self, frames: Sequence[np.ndarray],
               frame_indices: Sequence[int]) -> list[FrameDetections]:
        """Detect hands and objects in each frame; fits the background on ``frames`` if unfitted."""
        if len(frames) != len(frame_indices):
            raise ValueError(f"{len(frames)} frames but {len(frame_indices)} frame indices")
        if len(frames) == 0:
            return []
        h, w = frames[0].shape[:2]
        s = min(1.0, self.config.work_size / max(h, w))
        work = (h, w) if s == 1.0 else _work_shape(h, w, s)[::-1]
        if self._background is None or self._background.shape[:2] != work:
            self.fit_background(frames)
        return [self._detect_one(f, int(i)) for f, i in zip(frames, frame_indices, strict=True)]

    def masks(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hand mask incl. forearm, object mask, Lab image) at working size."""
        cfg = self.config
        if self._background is None or self._clean is None:
            raise RuntimeError("call fit_background (or detect) before masks")
        img = self._work(frame)
        lab = _to_lab(img)
        h, w = img.shape[:2]
        area = h * w
        wl = cfg.lightness_weight
        not_table = _weighted_distance(lab, self._clean, wl) > cfg.table_distance
        moving = _weighted_distance(lab, self._background, wl) > cfg.motion_distance
        ycc = cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb)
        skin = cv2.inRange(ycc, np.array(cfg.skin_low, np.uint8),
                           np.array(cfg.skin_high, np.uint8)) > 0
        seed = (skin & moving & not_table).astype(np.uint8)
        seed = cv2.morphologyEx(seed, cv2.MORPH_OPEN, _K3)
        seed = cv2.morphologyEx(seed, cv2.MORPH_CLOSE, _K3, iterations=2)
        hand = np.zeros((h, w), bool)
        for m in _components(seed, cfg.min_hand_area * area):
            hand |= m
        near = cv2.dilate(hand.astype(np.uint8), _K3, iterations=2).astype(bool)
        rest = cv2.morphologyEx((moving & not_table & ~hand).astype(np.uint8),
                                cv2.MORPH_OPEN, _K3)
        for m in _components(rest, cfg.min_object_area * area):
            # the forearm / sleeve: moving, reaching the border, touching the hand; an arm
            # entering the frame is taken as hand even when no skin was seen (dark skin, gloves)
            if _touches_border(m) and ((m & near).any() or m.sum() >= cfg.arm_area * area):
                hand |= m
        hand = _fill_holes(hand, cfg.hole_area * area)
        obj = not_table & ~cv2.dilate(hand.astype(np.uint8), _K3).astype(bool)
        return hand, obj, lab

    def _detect_one(self, frame: np.ndarray, frame_index: int) -> FrameDetections:
        cfg = self.config
        hand, obj, lab = self.masks(frame)
        h, w = hand.shape
        area = h * w
        s = self._scale
        colour = np.zeros((h, w), np.int32)
        colour[obj] = _nearest_reference(lab[obj], _REFERENCE_LAB, cfg.lightness_weight) + 1
        comps: list[np.ndarray] = []
        for c in np.unique(colour):
            if c == 0:
                continue
            m = cv2.morphologyEx((colour == c).astype(np.uint8), cv2.MORPH_OPEN, _K3)
            comps += _components(m, max(4.0, 0.25 * cfg.min_object_area * area))
        comps = _merge_similar(comps, lab, cfg)
        hand_near = cv2.dilate(hand.astype(np.uint8), _K3,
                               iterations=max(1, cfg.contact_margin)).astype(bool)
        objects, contact = [], []
        for m in comps:
            a = int(m.sum())
            if a < cfg.min_object_area * area:
                continue
            ys, xs = np.nonzero(m)
            box = (xs.min() / s, ys.min() / s, (xs.max() + 1) / s, (ys.max() + 1) / s)
            fill = a / max(1.0, (xs.max() - xs.min() + 1) * (ys.max() - ys.min() + 1))
            size = min(1.0, a / (4 * cfg.min_object_area * area))
            objects.append(Detection("object", tuple(float(v) for v in box),
                                     float(np.clip(0.5 + 0.5 * fill * size, 0.0, 1.0))))
            contact.append(bool((m & hand_near).any()))
        hands = []
        n, lbl, stats, _ = cv2.connectedComponentsWithStats(hand.astype(np.uint8), connectivity=8)
        for k in range(1, n):
            x, y, bw, bh, a = stats[k]
            if a < cfg.min_hand_area * area:
                continue
            box = (x / s, y / s, (x + bw) / s, (y + bh) / s)
            score = float(np.clip(0.5 + 0.5 * a / (4 * cfg.min_hand_area * area), 0.0, 1.0))
            hands.append(Detection("hand", tuple(float(v) for v in box), score))
        return FrameDetections(frame_index, hands, objects, contact)


def _similar_colour(a: np.ndarray, b: np.ndarray, cfg: ClassicalHOIConfig) -> bool:
    ca, cb = float(np.hypot(a[1], a[2])), float(np.hypot(b[1], b[2]))
    if ca > cfg.achromatic_chroma and cb > cfg.achromatic_chroma:
        ha, hb = np.degrees(np.arctan2(a[2], a[1])), np.degrees(np.arctan2(b[2], b[1]))
        return abs((ha - hb + 180.0) % 360.0 - 180.0) < cfg.merge_hue
    if ca <= cfg.achromatic_chroma and cb <= cfg.achromatic_chroma:
        return abs(float(a[0] - b[0])) < cfg.merge_lightness
    return False


def _merge_similar(comps: list[np.ndarray], lab: np.ndarray,
                   cfg: ClassicalHOIConfig) -> list[np.ndarray]:
    """Merge touching components of similar hue (shading splits one object into colours)."""
    if len(comps) < 2:
        return comps
    means = [lab[m].mean(axis=0) for m in comps]
    grown = [cv2.dilate(m.astype(np.uint8), _K3).astype(bool) for m in comps]
    parent = list(range(len(comps)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(comps)):
        for j in range(i + 1, len(comps)):
            if (grown[i] & comps[j]).any() and _similar_colour(means[i], means[j], cfg):
                parent[find(i)] = find(j)
    groups: dict[int, np.ndarray] = {}
    for i, m in enumerate(comps):
        r = find(i)
        groups[r] = groups[r] | m if r in groups else m.copy()
    return list(groups.values())

# --------------------------------------------------------------------------------------------
# learned backend (torchvision)

#: Label ids of the learned detector (0 is background).
HAND_LABEL, OBJECT_LABEL = 1, 2


@dataclass(frozen=True)
class TorchvisionHOIConfig:
    """Settings of the torchvision Faster R-CNN backend (MobileNetV3-Large FPN, no pretrained weights)."""

    #: shorter and longer side the model resizes images to
    min_size: int = 240
    max_size: int = 320
    #: score thresholds for hands and objects (the 100DOH defaults)
    hand_threshold: float = 0.5
    object_threshold: float = 0.5
    #: a hand box within this many pixels of an object box counts as contact
    contact_margin: float = 2.0
    learning_rate: float = 0.01
    batch_size: int = 4
    #: region proposals kept per image when training / detecting, and sampled ROIs per training
    #: image: a scene has a few hands and objects, and torchvision's defaults (2000 / 1000 / 512)
    #: make the box head ~4x slower on a CPU
    rpn_proposals_train: int = 300
    rpn_proposals_test: int = 150
    box_batch_size: int = 128
    #: torch CPU threads while training or detecting (None leaves torch's setting); on a
    #: shared CPU one thread is faster than two (threads that lose their core spin)
    num_threads: int | None = 1


def _build_frcnn(cfg: TorchvisionHOIConfig):
    from torchvision.models.detection import fasterrcnn_mobilenet_v3_large_fpn

    return fasterrcnn_mobilenet_v3_large_fpn(
        weights=None, weights_backbone=None, num_classes=3, min_size=cfg.min_size,
        max_size=cfg.max_size, rpn_pre_nms_top_n_train=cfg.rpn_proposals_train,
        rpn_post_nms_top_n_train=cfg.rpn_proposals_train,
        rpn_pre_nms_top_n_test=cfg.rpn_proposals_test,
        rpn_post_nms_top_n_test=cfg.rpn_proposals_test,
        box_batch_size_per_image=cfg.box_batch_size)


def _set_threads(cfg: TorchvisionHOIConfig) -> None:
    import torch

    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)


def _to_tensor(frame: np.ndarray):
    import torch

    rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)


def detection_targets(truth: pd.DataFrame, frame_index: int) -> dict[str, np.ndarray]:
    """Training target of one frame from ``frame_truth`` rows of its video: visible boxes with
    labels 1 = hand, 2 = object (the format :func:`train_hoi_detector` takes)."""
    t = truth[truth["frame_index"] == frame_index]
    if "visible" in t.columns:
        t = t[t["visible"].astype(bool)]
    return {"boxes": t[["x1", "y1", "x2", "y2"]].to_numpy(np.float32).reshape(-1, 4),
            "labels": np.where(t["kind"].to_numpy() == "hand", HAND_LABEL, OBJECT_LABEL)
            .astype(np.int64)}


def train_hoi_detector(images: Sequence[np.ndarray], targets: Sequence[Mapping[str, np.ndarray]],
                       steps: int, out_path: str | Path, seed: int = 0,
                       config: TorchvisionHOIConfig | None = None,
                       progress: Callable[[int, float], None] | None = None) -> TorchvisionHOIDetector:
    """Train the torchvision detector on BGR frames with ground-truth boxes; save a checkpoint.

    ``targets[i]`` has ``boxes`` (N, 4) corner pixels and ``labels`` (N,) with 1 = hand,
    2 = object (images without boxes are allowed). ``progress(step, loss)`` is called per step.
    """
    import torch

    cfg = config or TorchvisionHOIConfig()
    if len(images) != len(targets) or not images:
        raise ValueError(f"need matching non-empty images and targets, got {len(images)} and "
                         f"{len(targets)}")
    _set_threads(cfg)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = _build_frcnn(cfg)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=cfg.learning_rate, momentum=0.9, weight_decay=1e-4)
    # the model resizes every image to at most max_size anyway; shrinking first keeps a few
    # hundred training frames in a few hundred MB
    tensors, scales = [], []
    for im in images:
        s = min(1.0, cfg.max_size / max(im.shape[:2]))
        if s < 1.0:
            im = cv2.resize(im, _work_shape(im.shape[0], im.shape[1], s),
                            interpolation=cv2.INTER_AREA)
        tensors.append(_to_tensor(im))
        scales.append(s)
    tgts = []
    for t, s in zip(targets, scales, strict=True):
        boxes = torch.as_tensor(np.asarray(t["boxes"], np.float32).reshape(-1, 4) * s)
        labels = torch.as_tensor(np.asarray(t["labels"], np.int64).reshape(-1))
        tgts.append({"boxes": boxes, "labels": labels})
    for step in range(steps):
        idx = rng.choice(len(tensors), size=min(cfg.batch_size, len(tensors)), replace=False)
        losses = model([tensors[i] for i in idx], [tgts[i] for i in idx])
        loss = sum(losses.values())
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
        if progress is not None:
            progress(step, float(loss.detach()))
    model.eval()
    out_path = Path(out_path)
    atomic_torch_save({"state_dict": model.state_dict(), "config": asdict(cfg)}, out_path)
    return TorchvisionHOIDetector(model, cfg)


class TorchvisionHOIDetector:
    """Faster R-CNN (torchvision) hand/object detector; contact from hand-object box adjacency."""

    def __init__(self, model, config: TorchvisionHOIConfig | None = None) -> None:
        self.model = model.eval()
        self.config = config or TorchvisionHOIConfig()

    @classmethod
    def load(cls, path: str | Path, **overrides) -> TorchvisionHOIDetector:
        """Load a checkpoint written by :func:`train_hoi_detector` (config fields may be overridden)."""
        import torch

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"HOI detector checkpoint {path} does not exist")
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
            cfg = TorchvisionHOIConfig(**{**ckpt["config"], **overrides})
            model = _build_frcnn(cfg)
            model.load_state_dict(ckpt["state_dict"])
        except (KeyError, RuntimeError, TypeError) as e:
            raise ValueError(f"{path} is not a torchvision HOI checkpoint: {e}") from e
        return cls(model, cfg)

    def detect(self, frames: Sequence[np.ndarray],
               frame_indices: Sequence[int]) -> list[FrameDetections]:
        import torch

        if len(frames) != len(frame_indices):
            raise ValueError(f"{len(frames)} frames but {len(frame_indices)} frame indices")
        cfg = self.config
        _set_threads(cfg)
        out = []
        with torch.no_grad():
            for start in range(0, len(frames), 8):
                batch = [_to_tensor(f) for f in frames[start:start + 8]]
                preds = self.model(batch)
                for p, fi in zip(preds, frame_indices[start:start + 8], strict=True):
                    hands, objects = [], []
                    for b, lab, s in zip(p["boxes"].tolist(), p["labels"].tolist(),
                                         p["scores"].tolist(), strict=True):
                        if lab == HAND_LABEL and s >= cfg.hand_threshold:
                            hands.append(Detection("hand", tuple(b), float(s)))
                        elif lab == OBJECT_LABEL and s >= cfg.object_threshold:
                            objects.append(Detection("object", tuple(b), float(s)))
                    contact = [any(boxes_touch(o.box, h.box, cfg.contact_margin) for h in hands)
                               for o in objects]
                    out.append(FrameDetections(int(fi), hands, objects, contact))
        return out

    def region_features(self, frame: np.ndarray, boxes: Sequence[Sequence[float]],
                        output_size: int = 7):
        """ROI-pooled backbone features (K, C, output_size, output_size) of boxes in ``frame``."""
        import torch

        with torch.no_grad():
            images, _ = self.model.transform([_to_tensor(frame)])
            feats = self.model.backbone(images.tensors)
            fmap = feats["0"] if isinstance(feats, Mapping) else feats
            # boxes are in original pixels; the transform resized the image first
            rh, rw = images.image_sizes[0]
            scale_box = rw / frame.shape[1]
            spatial_scale = fmap.shape[-1] / images.tensors.shape[-1]
            b = torch.as_tensor(np.asarray(boxes, np.float32).reshape(-1, 4)) * scale_box
            return roi_features(fmap, b, output_size=output_size, spatial_scale=spatial_scale)


def roi_features(feature_map, boxes, output_size: int = 7, spatial_scale: float = 1.0,
                 mode: Literal["align", "pool"] = "align"):
    """Fixed-size features of each box by ROI pooling on a feature map (Sec. 3.4.1, feature set I).

    ``feature_map``: (C, H, W) or (1, C, H, W) tensor (a backbone map, or an image tensor);
    ``boxes``: (K, 4) corner boxes in input pixels; ``spatial_scale`` maps input pixels to
    feature-map cells (e.g. 1/16). Returns (K, C, output_size, output_size).
    """
    import torch
    from torchvision.ops import roi_align, roi_pool

    fmap = torch.as_tensor(feature_map)
    if fmap.dim() == 3:
        fmap = fmap.unsqueeze(0)
    if fmap.dim() != 4 or fmap.shape[0] != 1:
        raise ValueError(f"feature map must be (C,H,W) or (1,C,H,W), got {tuple(fmap.shape)}")
    b = torch.as_tensor(boxes, dtype=fmap.dtype).reshape(-1, 4)
    rois = torch.cat([torch.zeros(len(b), 1, dtype=fmap.dtype), b], dim=1)
    if mode == "align":
        return roi_align(fmap, rois, output_size=output_size, spatial_scale=spatial_scale,
                         sampling_ratio=2, aligned=True)
    if mode == "pool":
        return roi_pool(fmap, rois, output_size=output_size, spatial_scale=spatial_scale)
    raise ValueError(f"mode must be 'align' or 'pool', got {mode!r}")


# --------------------------------------------------------------------------------------------
# evaluation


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
        best, best_j = 0.0, -1
        for j, g in enumerate(cands):
            o = box_iou(box, g)
            if o > best:
                best, best_j = o, j
        if best >= iou and not used[key][best_j]:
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
