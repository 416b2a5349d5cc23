"""The interacted object: segmented where the fingertips touched it, then followed through the clip.

Issue #27, item 3. What a hand manipulated is what its fingertips reached and what then moves
with it, so:

1. **Segment** (:func:`segment_object`): on a frame where the object is seen whole (before the
   hand came, or after it left), GrabCut in a window around the place the fingertips touched,
   seeded there as "probably object", with the hands' own landmark masks and the window's border
   as "not object". The object is the foreground component under the seeds.
2. **Track** (:func:`track_object`): from that frame forward and backward, the object's patch is
   matched (normalised cross-correlation) near two predictions - where it stood (the camera's
   motion applied) and where the hand took it (shifted by the hand's own motion while the hand
   touches it). When neither matches (the hand covers it), a touched object follows the hand and
   an untouched one stays put. Each frame records the box, the match score and whether the
   object went with the hand.
3. **Facts** (:func:`track_facts`): the start and end boxes (frame-0 pixels), the displacement
   in object diagonals, whether the object left the surface (rose while held by more than half
   its height above where it rested), whether it ends in the hand, and, where it comes to rest,
   its relation to the region there (:func:`rest_relation`: ``in``, ``on`` or ``beside``).

Colour comes from the object's own pixels (:func:`mask_colour`), not the crop's background.
Coordinates are frame pixels, x right, y down.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class TrackConfig:
    """Settings of the segmentation and the track (sizes in hand or object diagonals)."""

    #: half side of the GrabCut window around the touched place, in hand diagonals
    window: float = 0.9
    #: radius of the "probably object" discs at the fingertips, in hand diagonals
    seed_radius: float = 0.12
    grabcut_iterations: int = 3
    #: a segment larger than this share of its window is the background, not an object
    max_window_share: float = 0.6
    #: a patch matches where its normalised cross-correlation reaches this
    min_match: float = 0.55
    #: search margin around each prediction, in object diagonals
    search: float = 0.5
    #: the hand touches the object when their boxes, the hand's grown by this share of its
    #: diagonal, overlap
    touch: float = 0.15
    #: displaced: the end centre is this many object diagonals from the start centre
    displaced: float = 0.5
    #: left the surface: while held, the object's bottom rose this share of its height above
    #: its resting bottom
    lifted: float = 0.5
    #: the object's state (held or at rest) changes when its match is nearer the other
    #: prediction by this many object diagonals
    hysteresis: float = 0.25
    #: a patch with a shorter side than this (pixels) matches clutter as well as the object:
    #: its track says nothing
    min_side: int = 12


@dataclass
class ObjectTrack:
    """The object's box per frame (``None`` before it is seen), the match score (0 where the
    box was predicted, not matched) and whether it went with the hand there."""

    seed_frame: int
    seed_box: Box
    mask: np.ndarray  # boolean, the seed box's size
    boxes: list[Box | None] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    held: list[bool] = field(default_factory=list)


@dataclass
class TrackFacts:
    """What the object's track says (boxes in frame-0 pixels)."""

    start_box: Box | None = None
    end_box: Box | None = None
    #: end centre from start centre, in object diagonals
    displacement: float = 0.0
    displaced: bool = False
    lifted: bool = False
    ends_in_hand: bool = False
    #: frames where the object went with the hand
    held_frames: int = 0
    #: gone from its place once the hand touched it, and not seen at rest after
    vanished: bool = False


def _grow(box: Box, m: float) -> Box:
    dx, dy = m * (box[2] - box[0]), m * (box[3] - box[1])
    return (box[0] - dx, box[1] - dy, box[2] + dx, box[3] + dy)


def _overlap(a: Box, b: Box) -> bool:
    return min(a[2], b[2]) > max(a[0], b[0]) and min(a[3], b[3]) > max(a[1], b[1])


def _diag(box: Box) -> float:
    return float(np.hypot(box[2] - box[0], box[3] - box[1]))


def _centre(box: Box) -> np.ndarray:
    return np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])


def _shift(box: Box, d: np.ndarray) -> Box:
    return (box[0] + d[0], box[1] + d[1], box[2] + d[0], box[3] + d[1])


def _apply(m: np.ndarray, pts) -> np.ndarray:
    pts = np.asarray(pts, float).reshape(-1, 2)
    return pts @ m[:, :2].T + m[:, 2]


def _map_box(m: np.ndarray, box: Box) -> Box:
    p = _apply(m, [(box[0], box[1]), (box[2], box[1]), (box[0], box[3]), (box[2], box[3])])
    return (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()),
            float(p[:, 1].max()))


def _between(to_first: Sequence[np.ndarray], a: int, b: int) -> np.ndarray:
    """The 2x3 transform taking frame-``a`` pixels to frame-``b`` pixels."""
    ma = np.vstack([to_first[a], [0, 0, 1]])
    mb = np.vstack([to_first[b], [0, 0, 1]])
    return (np.linalg.inv(mb) @ ma)[:2]


# --------------------------------------------------------------------------------------------
# segmentation


def segment_object(frame: np.ndarray, seeds: np.ndarray, hand_diag: float,
                   exclude: np.ndarray | None = None, config: TrackConfig | None = None,
                   changed: np.ndarray | None = None) -> tuple[Box, np.ndarray] | None:
    """The object at the seed points (the fingertips where they touched it, in this frame's
    pixels). When ``changed`` (the pixels that differ between before the hand came and after
    it left) holds a region near the seeds, that region is the object: it was taken, left or
    displaced there. Otherwise GrabCut in a window around the seeds (see module doc). Returns
    the object's box and its mask (the box's size), or ``None`` when no plausible object
    separates from the window."""
    cfg = config or TrackConfig()
    h, w = frame.shape[:2]
    seeds = np.asarray(seeds, float).reshape(-1, 2)
    c = seeds.mean(axis=0)
    half = max(8.0, cfg.window * hand_diag)
    x1, y1 = int(max(0, c[0] - half)), int(max(0, c[1] - half))
    x2, y2 = int(min(w, c[0] + half)), int(min(h, c[1] + half))
    if x2 - x1 < 8 or y2 - y1 < 8:
        return None
    if changed is not None:
        found = _changed_region(changed, seeds, (x1, y1, x2, y2), half, cfg)
        if found is not None:
            return found
    win = np.ascontiguousarray(frame[y1:y2, x1:x2])
    gc = np.full(win.shape[:2], cv2.GC_PR_BGD, np.uint8)
    r = max(2, round(cfg.seed_radius * hand_diag))
    seed_mask = np.zeros(win.shape[:2], np.uint8)
    for p in seeds:
        cv2.circle(seed_mask, (round(p[0] - x1), round(p[1] - y1)), r, 1, -1)
    gc[seed_mask > 0] = cv2.GC_PR_FGD
    band = max(1, round(0.04 * min(win.shape[:2])))
    # the window's border is background only where the frame goes on beyond it
    if x1 > 0:
        gc[:, :band] = cv2.GC_BGD
    if y1 > 0:
        gc[:band, :] = cv2.GC_BGD
    if x2 < w:
        gc[:, -band:] = cv2.GC_BGD
    if y2 < h:
        gc[-band:, :] = cv2.GC_BGD
    if exclude is not None:
        gc[exclude[y1:y2, x1:x2]] = cv2.GC_BGD
    if not (gc == cv2.GC_PR_FGD).any():
        return None
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    # GrabCut starts its colour models by k-means on OpenCV's global random generator: seeded
    # here, a clip's segment does not depend on what ran before it (the clips before it in a
    # batch moved real-dev's segments and so its decisions)
    cv2.setRNGSeed(0)
    try:
        cv2.grabCut(win, gc, None, bgd, fgd, cfg.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return None
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
    n, lbl = cv2.connectedComponents(fg, connectivity=8)
    under = np.unique(lbl[(seed_mask > 0) & (fg > 0)])
    under = under[under > 0]
    if not len(under):
        return None
    obj = np.isin(lbl, under)
    if obj.mean() > cfg.max_window_share or obj.sum() < 9:
        return None
    ys, xs = np.nonzero(obj)
    bx1, by1, bx2, by2 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
    box = (float(x1 + bx1), float(y1 + by1), float(x1 + bx2), float(y1 + by2))
    return box, obj[by1:by2, bx1:bx2].copy()


def _changed_region(changed: np.ndarray, seeds: np.ndarray, window: tuple[int, int, int, int],
                    half: float, cfg: TrackConfig) -> tuple[Box, np.ndarray] | None:
    """The changed component nearest the seeds within the window (at most half a window from
    their centre), as a box and mask; ``None`` when there is none or it fills the window."""
    x1, y1, x2, y2 = window
    win = changed[y1:y2, x1:x2].astype(np.uint8)
    win = cv2.morphologyEx(win, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lbl, stats, _ = cv2.connectedComponentsWithStats(win, connectivity=8)
    if n <= 1:
        return None
    c = seeds.mean(axis=0) - np.array([x1, y1])
    ys, xs = np.mgrid[0:win.shape[0], 0:win.shape[1]]
    dist = np.hypot(xs - c[0], ys - c[1])
    best, best_d = 0, np.inf
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < max(9, 0.01 * win.size):
            continue
        d = float(dist[lbl == k].min())
        if d < best_d:
            best, best_d = k, d
    if best == 0 or best_d > 0.5 * half:
        return None
    obj = lbl == best
    if obj.mean() > cfg.max_window_share:
        return None
    bx, by, bw, bh = stats[best, :4]
    box = (float(x1 + bx), float(y1 + by), float(x1 + bx + bw), float(y1 + by + bh))
    return box, obj[by:by + bh, bx:bx + bw].copy()


# --------------------------------------------------------------------------------------------
# track


def _match(grey: np.ndarray, templ: np.ndarray, around: Box, margin: float,
           mask: np.ndarray | None = None) -> tuple[float, Box | None]:
    """Best normalised cross-correlation of ``templ`` (over its ``mask``'s pixels: the
    object's, not the background's it was cut with) in ``grey`` within ``around`` grown by
    ``margin`` pixels, and the box it matched."""
    h, w = grey.shape
    th, tw = templ.shape
    x1 = int(max(0, around[0] - margin))
    y1 = int(max(0, around[1] - margin))
    x2 = int(min(w, around[2] + margin))
    y2 = int(min(h, around[3] + margin))
    if x2 - x1 < tw or y2 - y1 < th or th < 3 or tw < 3:
        return 0.0, None
    if mask is not None and mask.shape == templ.shape and 9 <= mask.sum() < mask.size:
        res = cv2.matchTemplate(grey[y1:y2, x1:x2], templ, cv2.TM_CCOEFF_NORMED,
                                mask=mask.astype(np.uint8))
        res[~np.isfinite(res)] = -1.0
    else:
        res = cv2.matchTemplate(grey[y1:y2, x1:x2], templ, cv2.TM_CCOEFF_NORMED)
    _, best, _, loc = cv2.minMaxLoc(res)
    if not np.isfinite(best):
        return 0.0, None
    bx, by = x1 + loc[0], y1 + loc[1]
    return float(best), (float(bx), float(by), float(bx + tw), float(by + th))


def track_object(frames: Sequence[np.ndarray], hand_boxes: Sequence[Box | None],
                 hand_centres: Sequence[np.ndarray | None], seed_frame: int, seed_box: Box,
                 mask: np.ndarray, to_first: Sequence[np.ndarray],
                 config: TrackConfig | None = None) -> ObjectTrack:
    """The object's track through ``frames`` from its box on ``seed_frame`` (module doc, 2).
    ``hand_boxes`` / ``hand_centres``: the followed hand's box and landmark centre per frame
    (``None`` without a hand); ``to_first``: each frame's pixels to frame 0's."""
    cfg = config or TrackConfig()
    n = len(frames)
    greys = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]
    x1, y1, x2, y2 = (int(round(v)) for v in seed_box)
    templ = greys[seed_frame][y1:y2, x1:x2].copy()
    tmask = mask
    if tmask is not None and tmask.shape != templ.shape:
        tmask = cv2.resize(tmask.astype(np.uint8), (templ.shape[1], templ.shape[0]),
                           interpolation=cv2.INTER_NEAREST).astype(bool)
    tr = ObjectTrack(seed_frame, seed_box, mask, [None] * n, [0.0] * n, [False] * n)
    tr.boxes[seed_frame], tr.scores[seed_frame] = seed_box, 1.0
    for step in (1, -1):
        box = seed_box
        t = seed_frame
        while 0 <= t + step < n:
            u = t + step
            still = _map_box(_between(to_first, t, u), box)
            preds = [(still, False)]
            ha, hb = hand_boxes[t], hand_boxes[u]
            touching = ha is not None and hb is not None and _overlap(
                _grow(ha, cfg.touch), box)
            if touching and hand_centres[t] is not None and hand_centres[u] is not None:
                d = hand_centres[u] - _apply(_between(to_first, t, u), hand_centres[t])[0]
                preds.append((_shift(still, d), True))
            margin = cfg.search * _diag(box)
            best, best_box, best_held = 0.0, None, False
            for p, with_hand in preds:
                s, b = _match(greys[u], templ, p, margin, tmask)
                if s > best:
                    best, best_box, best_held = s, b, with_hand
            if best >= cfg.min_match and best_box is not None:
                box, held = best_box, best_held
                if touching and len(preds) == 2:
                    # matched: it went with the hand when it is nearer the hand's prediction;
                    # while the hand barely moves the two agree, and the object stays as held
                    # or as left as it was
                    # with hysteresis: the state changes only when the match is nearer the
                    # other prediction by a quarter of the object's size (flow noise and a
                    # slow hand would flip it every frame)
                    dc = [np.linalg.norm(_centre(best_box) - _centre(p)) for p, _ in preds]
                    gap = cfg.hysteresis * _diag(box)
                    if tr.held[t]:
                        held = not dc[0] + gap < dc[1]
                    else:
                        held = dc[1] + gap < dc[0]
            else:
                best = 0.0
                # unseen (covered by the hand, or gone): a touched object goes with the hand
                # when the hand moved it before, else it stays put
                was_held = tr.held[t]
                box, held = (preds[1][0], True) if (len(preds) == 2 and was_held) \
                    else (still, False)
            tr.boxes[u], tr.scores[u], tr.held[u] = box, best, held
            t = u
    return tr


# --------------------------------------------------------------------------------------------
# facts


def track_facts(track: ObjectTrack, to_first: Sequence[np.ndarray],
                hand_boxes: Sequence[Box | None], config: TrackConfig | None = None
                ) -> TrackFacts:
    """Start and end, displacement, left-the-surface and ends-in-hand of a track (module doc,
    3); boxes in frame-0 pixels."""
    cfg = config or TrackConfig()
    seen = [t for t, b in enumerate(track.boxes) if b is not None]
    out = TrackFacts()
    sb = track.seed_box
    if not seen or min(sb[2] - sb[0], sb[3] - sb[1]) < cfg.min_side:
        return out
    first = [_map_box(to_first[t], track.boxes[t]) for t in seen]
    start, end = first[0], first[-1]
    out.start_box, out.end_box = start, end
    size = max(1.0, _diag(start))
    out.displacement = float(np.linalg.norm(_centre(end) - _centre(start)) / size)
    out.displaced = out.displacement >= cfg.displaced
    out.held_frames = int(sum(track.held[t] for t in seen))
    height = max(1.0, start[3] - start[1])
    rest_bottom = start[3]
    out.lifted = any(track.held[t] and rest_bottom - b[3] >= cfg.lifted * height
                     for t, b in zip(seen, first, strict=True))
    last = seen[-1]
    # in the hand at the end: it went with the hand in the last frame the hand was seen, and
    # either the hand is still there or it left (the object went out of view with it)
    with_hand = [t for t in seen if hand_boxes[t] is not None]
    if with_hand:
        t = with_hand[-1]
        # the last time the hand was seen it held the object, or it held it on the way out
        # and the object was not seen at rest after
        held_late = [u for u in with_hand if track.held[u]]
        unseen_after = bool(held_late) and all(track.scores[u] == 0.0 or track.held[u]
                                                for u in seen if u > held_late[-1])
        out.ends_in_hand = (bool(track.held[t]) and (t == last or track.scores[last] == 0.0)) \
            or (bool(held_late) and held_late[-1] > track.seed_frame and unseen_after
                and out.displaced)
    # gone from where it stood and never seen at rest after the hand touched it: it went
    # with the hand (out of view, or covered by it)
    touched = [u for u in seen if u > track.seed_frame and hand_boxes[u] is not None
               and _overlap(_grow(hand_boxes[u], cfg.touch), track.boxes[u])]
    if touched and not out.ends_in_hand:
        after = [u for u in seen if u > touched[-1]]
        out.vanished = bool(after) and all(track.scores[u] == 0.0 for u in after) \
            and len(after) >= 2
        out.ends_in_hand = out.vanished
    return out


def rest_relation(end: Box, region: Box, into_area: float = 2.0) -> str:
    """Where an object resting at ``end`` is relative to ``region`` (same pixels): ``in`` when
    its centre lies inside a region at least ``into_area`` times its size, ``on`` when its
    bottom lies on the region's upper part (above the region's middle, within its width), else
    ``beside``."""
    c = _centre(end)
    area = max(1.0, (end[2] - end[0]) * (end[3] - end[1]))
    big = (region[2] - region[0]) * (region[3] - region[1]) >= into_area * area
    inside = region[0] <= c[0] <= region[2] and region[1] <= c[1] <= region[3]
    if inside and big:
        return "in"
    mid = (region[1] + region[3]) / 2
    if region[0] <= c[0] <= region[2] and region[1] - 0.25 * (end[3] - end[1]) <= end[3] <= mid:
        return "on"
    return "beside"


def mask_colour(frame: np.ndarray, box: Box, mask: np.ndarray) -> list[tuple[str, float]]:
    """Colour words of the object's own pixels (``mask`` over ``box`` in ``frame``) with their
    share, most common first (the nearest basic colour term in Lab, lightness counted half)."""
    from h2r_pipeline.video_understanding.objects.pretrained_namer import (
        _COLOUR_LAB,
        _COLOUR_WORDS,
    )

    x1, y1, x2, y2 = (int(round(v)) for v in box)
    patch = frame[y1:y2, x1:x2]
    if patch.size == 0:
        return []
    m = mask
    if m.shape != patch.shape[:2]:
        m = cv2.resize(m.astype(np.uint8), (patch.shape[1], patch.shape[0]),
                       interpolation=cv2.INTER_NEAREST).astype(bool)
    if not m.any():
        return []
    lab = cv2.cvtColor(patch.astype(np.float32) / 255.0, cv2.COLOR_BGR2Lab)[m]
    diff = (lab[:, None, :] - _COLOUR_LAB[None]) * np.array([0.5, 1.0, 1.0], np.float32)
    votes = np.bincount(np.argmin((diff * diff).sum(axis=2), axis=1),
                        minlength=len(_COLOUR_WORDS))
    share = votes / max(1, votes.sum())
    order = np.argsort(-share, kind="stable")
    return [(_COLOUR_WORDS[i], float(share[i])) for i in order if share[i] > 0]
