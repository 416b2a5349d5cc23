"""The weight-free hand-object detector backend (:class:`ClassicalHOIDetector`, Sec. 3.4.1).

Made for fixed-camera table-top clips such as the synthetic renders: a background and
table-colour model of the clip, skin segmentation for hands, colour segmentation for objects,
connected components, and contact from hand and object masks touching. Offline, no weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from h2r_pipeline.video_understanding.hoi.detection import Detection, FrameDetections, scaled_size
from h2r_pipeline.vocabulary import COLOURS


@dataclass(frozen=True)
class ClassicalHOIConfig:
    """Settings of the weight-free detector; pixel sizes refer to the working resolution."""

    #: longest image side the segmentation works at (boxes are scaled back to full size)
    work_size: int = 192
    #: a frame whose longest side is below ``work_size`` is enlarged by the smallest whole
    #: factor that reaches it (160x120: 2x). Worked at its own size, the 3x3 openings erased
    #: thin and small objects (a spoon is 2-3 pixels wide at 160x120)
    upscale_small: bool = True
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
    #: also keep a still sleeve out of the objects: non-table components that reach the
    #: border and join the hand, directly or through each other (an arm that rests where it
    #: is in most frames is in the median background, so the moving-arm rule misses it)
    still_arm: bool = True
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
       A still sleeve (in the median background) reaching from the hand to the border is
       kept out of the objects, but not added to the hand's box.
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
    def _work_scale(self, h: int, w: int) -> float:
        """Factor from a frame to the working image: down to ``work_size``, or a whole factor
        up for small frames (``upscale_small``)."""
        cfg = self.config
        if cfg.upscale_small and max(h, w) < cfg.work_size:
            return float(math.ceil(cfg.work_size / max(h, w)))
        return min(1.0, cfg.work_size / max(h, w))

    def _work(self, frame: np.ndarray) -> np.ndarray:
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"expected a BGR uint8 HxWx3 frame, got {frame.dtype} {frame.shape}")
        h, w = frame.shape[:2]
        s = self._work_scale(h, w)
        self._scale = s
        if s == 1.0:
            return frame
        if s > 1.0:
            return cv2.resize(frame, scaled_size(h, w, s), interpolation=cv2.INTER_LINEAR)
        if s <= 0.5 and h % 2 == 0 and w % 2 == 0:
            # an exact 2x2 box average first: cv2's integer-factor path is ~3x faster than one
            # INTER_AREA step of a fractional factor, and the result is the same kind of average
            frame = cv2.resize(frame, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        return cv2.resize(frame, scaled_size(h, w, s), interpolation=cv2.INTER_AREA)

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
        s = self._work_scale(h, w)
        work = (h, w) if s == 1.0 else scaled_size(h, w, s)[::-1]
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
        if cfg.still_arm and hand.any():
            arm = _still_arm(hand, obj, cfg.min_object_area * area)
            obj &= ~cv2.dilate(arm.astype(np.uint8), _K3).astype(bool)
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


def _still_arm(hand: np.ndarray, obj: np.ndarray, min_area: float, rounds: int = 3
               ) -> np.ndarray:
    """Mask of the object-mask components that reach the image border and join the hand, or a
    component joined that way (a sleeve in two colours), up to ``rounds`` links."""
    arm = np.zeros_like(hand)
    reach = hand
    for _ in range(rounds):
        near = cv2.dilate(reach.astype(np.uint8), _K3, iterations=2).astype(bool)
        rest = cv2.morphologyEx((obj & ~arm).astype(np.uint8), cv2.MORPH_OPEN, _K3)
        new = [m for m in _components(rest, min_area) if _touches_border(m) and (m & near).any()]
        if not new:
            break
        for m in new:
            arm |= m
        reach = hand | arm
    return arm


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
