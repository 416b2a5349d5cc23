"""The hand and the arm behind it, to keep out of the object a hand touches.

The physical path takes the touched object from class-free proposals near the fingertips
(``actions/physical_interaction.py``). The landmark skeleton covers only the middle of each
finger, and a sleeve or a bare forearm joins the hand at the wrist, so what is left of the hand
and the arm is often the region nearest the fingertips: on renders the sleeve is one flat
colour and became "the object" in most clips. Two regions are kept out:

* the hand: the convex hull of its 21 landmarks, dilated by a share of the hand's size (the
  fingers' width and the landmarks' error);
* the arm: the regions of one colour (a sleeve, a cuff, bare skin; the colour may shade
  slowly) flood-filled from seeds just behind the wrist, around the forearm direction (away
  from the middle finger's base), never through the hand, that reach the frame border and are
  smaller than the table. An arm leaves the frame; a block lying behind the wrist does not,
  and the table or the wall is too large.

Works the same on renders and on recorded footage: it reads only the landmarks and the pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from h2r_pipeline.video_understanding.hoi.hands import Hand


@dataclass(frozen=True)
class ArmRegionConfig:
    """Settings of :func:`hand_and_arm_mask` (lengths in palm widths: the distance between the
    index and little finger knuckles, landmarks 5 and 17)."""

    #: the hand's landmark hull grown by this share of the hand's size (its box diagonal)
    hull_dilation: float = 0.12
    #: seeds of the arm: this far beyond the grown hull, behind the wrist, at these angles
    #: (degrees) off the forearm axis (the landmarks' wrist direction is often tens of
    #: degrees off the arm's on a foreshortened hand)
    seed_gap: float = 0.35
    seed_angles: tuple[float, ...] = (0.0, -25.0, 25.0, -50.0, 50.0, -75.0, 75.0)
    #: flood fill: a pixel joins when its colour is within this per BGR channel of the
    #: seed's (a fixed range: a floating one leaks along soft shadows into the table)
    colour_tolerance: int = 14
    #: a filled region is part of the arm when it is at most this wide across its own long
    #: axis (4 standard deviations, in palm widths; a forearm is about 1-3 at any view, the
    #: table and the wall far wider) and covers at most ``max_area`` of the frame. A strip of
    #: table taken with it costs nothing (nothing to name lies there); an arm left out becomes
    #: "the object", so the limits are loose
    max_width: float = 4.0
    max_area: float = 0.25
    #: the first region of a chain must come within this distance of the grown hull (palm
    #: widths): the arm joins the hand
    join: float = 0.5
    #: an arm region that does not reach the frame border is followed beyond its far end
    #: (a bare wrist, then the sleeve) at most this many times
    links: int = 3


def hand_hull_mask(hand: Hand, shape: tuple[int, int], dilation: float = 0.12) -> np.ndarray:
    """Boolean (H, W) mask of the hand's landmark hull grown by ``dilation`` x its box
    diagonal (fingers are wider than the skeleton's lines)."""
    h, w = shape
    xy = hand.landmarks[:, :2]
    m = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(m, cv2.convexHull(np.round(xy).astype(np.int32)), 1)
    size = float(np.linalg.norm(xy.max(axis=0) - xy.min(axis=0)))
    r = max(1, round(dilation * size))
    m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return m.astype(bool)


def _seed(hull: np.ndarray, wrist: np.ndarray, direction: np.ndarray, gap: float
          ) -> tuple[int, int] | None:
    """The first pixel beyond the hull from ``wrist`` along ``direction``, ``gap`` further."""
    h, w = hull.shape
    for r in range(0, h + w):
        q = wrist + direction * r
        x, y = int(round(q[0])), int(round(q[1]))
        if not (0 <= x < w and 0 <= y < h):
            return None
        if not hull[y, x]:
            q = wrist + direction * (r + gap)
            x, y = int(round(q[0])), int(round(q[1]))
            return (x, y) if 0 <= x < w and 0 <= y < h else None
    return None


def _fill(img: np.ndarray, blocked: np.ndarray, pt: tuple[int, int], tol: int) -> np.ndarray:
    """Boolean (H, W) region of the colour at ``pt`` (fixed range ``tol``), 4-connected,
    never entering the nonzero pixels of ``blocked`` ((H+2, W+2), as ``cv2.floodFill``)."""
    fill = blocked.copy()
    cv2.floodFill(img, fill, pt, 0, (tol,) * 3, (tol,) * 3,
                  4 | cv2.FLOODFILL_MASK_ONLY | cv2.FLOODFILL_FIXED_RANGE | (255 << 8))
    return fill[1:-1, 1:-1] == 255


def _width(region: np.ndarray) -> float:
    """The region's width across its long axis: 4 standard deviations along the minor axis."""
    ys, xs = np.nonzero(region)
    if len(xs) < 3:
        return 0.0
    cov = np.cov(np.stack([xs, ys]).astype(np.float64))
    return 4.0 * float(np.sqrt(max(np.linalg.eigvalsh(cov)[0], 0.0)))


def _reaches_border(region: np.ndarray) -> bool:
    return bool(region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any())


def arm_mask(frame_bgr: np.ndarray, hand: Hand, hull: np.ndarray,
             config: ArmRegionConfig | None = None, smooth: np.ndarray | None = None
             ) -> np.ndarray:
    """Boolean (H, W) mask of the arm behind ``hand``: chains of one-colour regions grown
    from seeds behind the wrist (never through the hand's ``hull``), each narrow (a limb,
    not the table) and the last reaching the frame border (see the module doc)."""
    cfg = config or ArmRegionConfig()
    h, w = frame_bgr.shape[:2]
    out = np.zeros((h, w), bool)
    xy = hand.landmarks[:, :2]
    wrist, base = xy[0], xy[9]
    axis = wrist - base
    norm = float(np.linalg.norm(axis))
    palm = float(np.linalg.norm(xy[5] - xy[17]))
    if norm < 1e-6 or palm < 1.0:
        return out
    axis = axis / norm
    img = cv2.GaussianBlur(frame_bgr, (5, 5), 0) if smooth is None else smooth
    hull = hull.astype(bool)
    k = 2 * max(1, round(cfg.join * palm)) + 1
    near = cv2.dilate(hull.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
                      ).astype(bool)
    for deg in cfg.seed_angles:
        a = np.radians(deg)
        d = np.array([axis[0] * np.cos(a) - axis[1] * np.sin(a),
                      axis[0] * np.sin(a) + axis[1] * np.cos(a)])
        chain = np.zeros((h, w), bool)
        stop = hull.copy()
        for link in range(cfg.links + 1):
            pt = _seed(stop, wrist, d, cfg.seed_gap * palm)
            if pt is None or out[pt[1], pt[0]]:
                break
            blocked = np.zeros((h + 2, w + 2), np.uint8)
            blocked[1:-1, 1:-1] = stop
            region = _fill(img, blocked, pt, cfg.colour_tolerance)
            if region.sum() > cfg.max_area * h * w or _width(region) > cfg.max_width * palm:
                break
            if link == 0 and not (region & near).any():
                break
            chain |= region
            stop |= region
            if _reaches_border(region):
                out |= chain
                break
    return out


def hand_and_arm_mask(frame_bgr: np.ndarray, hands: Sequence[Hand],
                      config: ArmRegionConfig | None = None, hull: bool = True) -> np.ndarray:
    """Boolean (H, W) mask of every hand (dilated landmark hull) and the arm joined to it;
    the arm alone with ``hull=False`` (for a segmentation seeded at the fingertips, which lie
    inside the hull)."""
    cfg = config or ArmRegionConfig()
    h, w = frame_bgr.shape[:2]
    out = np.zeros((h, w), bool)
    if not hands:
        return out
    smooth = cv2.GaussianBlur(frame_bgr, (5, 5), 0)
    for hand in hands:
        grown = hand_hull_mask(hand, (h, w), cfg.hull_dilation)
        out |= arm_mask(frame_bgr, hand, grown, cfg, smooth)
        if hull:
            out |= grown
    return out
