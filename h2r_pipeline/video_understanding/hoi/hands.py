"""Hands in a frame: MediaPipe's pretrained palm detector and hand-landmark model.

The hand-object detector of the paper (100DOH) cannot be had here, but MediaPipe's two hand
models ship inside the ``mediapipe==0.10.21`` wheel (Apache-2.0) as ``.tflite`` files. They are
run with ``ai-edge-litert``; mediapipe itself is never imported (it pins numpy<2). What MediaPipe
does around the two networks is written here from its published graph settings:

1. Palm detection (192x192 letterboxed RGB in [0, 1]): 2016 SSD anchors on a 24x24 grid (stride
   8, 2 anchors a cell) and a 12x12 grid (stride 16, 6 anchors a cell), fixed anchor size;
   each anchor regresses a box and 7 palm keypoints; sigmoid scores; weighted NMS at IoU 0.3.
2. Hand region: the palm box turned so the wrist -> middle-finger-base keypoints point up, grown
   2.6x, shifted half a box towards the fingers and made square.
3. Hand landmarks (224x224 RGB in [0, 1] cut from that rotated region): 21 keypoints (wrist,
   4 per finger, tips at 4, 8, 12, 16, 20), a hand-presence score, handedness.

Coordinates are float pixels of the frame, x right, y down.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

#: the wheel the model files come from (installed with ``pip install --no-deps``: ``make venv``)
MEDIAPIPE_DIST = "mediapipe"
MEDIAPIPE_VERSION = "0.10.21"
PALM_MODELS = {"full": "mediapipe/modules/palm_detection/palm_detection_full.tflite",
               "lite": "mediapipe/modules/palm_detection/palm_detection_lite.tflite"}
LANDMARK_MODELS = {"full": "mediapipe/modules/hand_landmark/hand_landmark_full.tflite",
                   "lite": "mediapipe/modules/hand_landmark/hand_landmark_lite.tflite"}

#: landmark indices of the wrist and the five fingertips (thumb, index, middle, ring, pinky)
WRIST = 0
FINGERTIPS = (4, 8, 12, 16, 20)
#: the bones of the hand skeleton (pairs of landmark indices), for drawing and hand masks
BONES = ((0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (5, 9), (9, 10),
         (10, 11), (11, 12), (9, 13), (13, 14), (14, 15), (15, 16), (13, 17), (0, 17),
         (17, 18), (18, 19), (19, 20))

#: when the handtrack boxes are a hand source (``HandLandmarkerConfig.handtrack``)
HANDTRACK_MODES = ("off", "frames", "clips")
PALM_INPUT = 192
LANDMARK_INPUT = 224


def model_file(relative: str) -> Path:
    """Path of a model file inside the installed mediapipe wheel (never imported)."""
    try:
        dist = importlib.metadata.distribution(MEDIAPIPE_DIST)
    except importlib.metadata.PackageNotFoundError as e:
        raise FileNotFoundError(
            f"the MediaPipe hand models come from the {MEDIAPIPE_DIST}=={MEDIAPIPE_VERSION} wheel, "
            f"which is not installed: run `make venv` (it runs `pip install --no-deps "
            f"{MEDIAPIPE_DIST}=={MEDIAPIPE_VERSION}`)") from e
    path = Path(str(dist.locate_file(relative)))
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing from the installed {MEDIAPIPE_DIST} "
                                f"{dist.version} (the models ship in {MEDIAPIPE_VERSION})")
    return path


@lru_cache(maxsize=1)
def palm_anchors() -> np.ndarray:
    """The 2016 SSD anchor centres (x, y) in [0, 1] of the 192x192 palm detector.

    Layer strides 8, 16, 16, 16 with one aspect ratio and an extra interpolated scale give two
    anchors per layer and cell; layers of equal stride share a grid, so the 16-stride grid has
    six anchors a cell. With a fixed anchor size only the centres matter (width = height = 1).
    """
    strides = (8, 16, 16, 16)
    out = []
    i = 0
    while i < len(strides):
        j = i
        while j < len(strides) and strides[j] == strides[i]:
            j += 1
        per_cell = 2 * (j - i)
        n = int(np.ceil(PALM_INPUT / strides[i]))
        ys, xs = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        centres = np.stack([xs.ravel(), ys.ravel()], axis=1)
        out.append(np.repeat(centres, per_cell, axis=0))
        i = j
    return np.concatenate(out).astype(np.float32)


@dataclass
class PalmDetection:
    """A palm: box (x1, y1, x2, y2) and 7 keypoints (7, 2), both in frame pixels; score."""

    box: np.ndarray
    keypoints: np.ndarray
    score: float


@dataclass
class Hand:
    """One hand: 21 landmarks (21, 3) in frame pixels (z relative, in pixels of x), presence
    score, handedness score (>0.5: the model's "right"), and the palm detection it came from."""

    landmarks: np.ndarray
    score: float
    handedness: float
    palm: PalmDetection
    #: True for a hand filled in between two model frames (not seen by the landmark model)
    interpolated: bool = False
    #: True for a hand known only as a box of the second detector (``handtrack``): its
    #: landmarks are a hand template laid into the box (:func:`box_hand_landmarks`)
    box_only: bool = False

    @property
    def fingertips(self) -> np.ndarray:
        """(5, 2) pixel positions of the thumb, index, middle, ring and pinky tips."""
        return self.landmarks[list(FINGERTIPS), :2]

    def box(self, pad: float = 0.1) -> tuple[float, float, float, float]:
        """The landmarks' bounding box grown by ``pad`` x its size on each side."""
        xy = self.landmarks[:, :2]
        x1, y1 = xy.min(axis=0)
        x2, y2 = xy.max(axis=0)
        px, py = pad * (x2 - x1), pad * (y2 - y1)
        return float(x1 - px), float(y1 - py), float(x2 + px), float(y2 + py)

    def mask(self, shape: tuple[int, int], thickness: float = 0.12) -> np.ndarray:
        """Boolean (H, W) mask of the hand: the palm polygon and the finger bones drawn with
        a width of ``thickness`` x the hand's size."""
        h, w = shape
        xy = self.landmarks[:, :2]
        size = float(np.linalg.norm(xy.max(axis=0) - xy.min(axis=0)))
        t = max(2, round(thickness * size))
        m = np.zeros((h, w), np.uint8)
        palm = np.round(xy[[0, 1, 5, 9, 13, 17]]).astype(np.int32)
        cv2.fillConvexPoly(m, cv2.convexHull(palm), 1)
        for a, b in BONES:
            pa, pb = (round(float(v)) for v in xy[a]), (round(float(v)) for v in xy[b])
            cv2.line(m, tuple(pa), tuple(pb), 1, t)
        for p in xy:
            cv2.circle(m, (round(float(p[0])), round(float(p[1]))), max(1, t // 2), 1, -1)
        return m.astype(bool)


def _weighted_nms(boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray,
                  iou: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """MediaPipe's weighted NMS: each cluster of boxes overlapping the best remaining one by
    more than ``iou`` becomes one detection whose box and keypoints are the score-weighted
    mean of the cluster's, with the best score."""
    order = np.argsort(-scores)
    remaining = list(order)
    out = []
    area = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None)
    while remaining:
        best = remaining[0]
        rest = np.array(remaining)
        ix = np.clip(np.minimum(boxes[rest, 2], boxes[best, 2])
                     - np.maximum(boxes[rest, 0], boxes[best, 0]), 0, None)
        iy = np.clip(np.minimum(boxes[rest, 3], boxes[best, 3])
                     - np.maximum(boxes[rest, 1], boxes[best, 1]), 0, None)
        inter = ix * iy
        union = area[rest] + area[best] - inter
        overlap = np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)
        cluster = rest[overlap > iou]
        if len(cluster) == 0:  # degenerate best box: keep it alone
            cluster = np.array([best])
        wts = scores[cluster][:, None]
        box = (boxes[cluster] * wts).sum(axis=0) / wts.sum()
        kps = (keypoints[cluster] * wts[:, :, None]).sum(axis=0) / wts.sum()
        out.append((box, kps, float(scores[best])))
        keep = set(cluster.tolist())
        remaining = [r for r in remaining if r not in keep]
    return out


def _letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, float, float, float]:
    """``rgb`` scaled to fit ``size`` x ``size`` and centred on black; returns the image and the
    (scale, x offset, y offset) that map letterbox pixels back: frame = (lb - offset) / scale."""
    h, w = rgb.shape[:2]
    s = size / max(h, w)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    small = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    out = np.zeros((size, size, 3), np.uint8)
    ox, oy = (size - nw) // 2, (size - nh) // 2
    out[oy:oy + nh, ox:ox + nw] = small
    return out, s, float(ox), float(oy)


@dataclass(frozen=True)
class HandLandmarkerConfig:
    """Settings of :class:`HandLandmarker`; the defaults are MediaPipe's hand-tracking graph's."""

    #: which model files: ``full`` or ``lite``
    palm_model: str = "full"
    landmark_model: str = "full"
    #: lowest palm score kept (below MediaPipe's 0.5: the landmark model's presence score
    #: verifies each palm, and small hands in 240-pixel clips score 0.2-0.5), NMS overlap,
    #: most hands per frame
    min_palm_score: float = 0.25
    nms_iou: float = 0.3
    max_hands: int = 2
    #: lowest hand-presence score of the landmark model for a hand to count
    min_presence: float = 0.5
    #: hand region from the palm box: scale, shift towards the fingers (in box heights)
    roi_scale: float = 2.6
    roi_shift: float = -0.5
    #: also detect palms in the square tiles of a wide (or tall) frame, where hands are
    #: larger after the resize to 192 pixels than in the letterboxed whole frame
    tiles: bool = False
    #: after the tiles gave nothing (and no hand is followed), also squares of half the
    #: frame's short side, half a side apart: hands twice as large again at the model's input
    #: (whole-body views, where a hand is 20-30 pixels; real-dev 2026-12-22: they find the
    #: hands of a standing person that nothing else finds, and false hands on close-ups);
    #: scheduled tracking only
    half_tiles: bool = False
    #: a second hand source where the palm model (whole frame, tiles, half tiles) gives no
    #: hand the landmark model verifies: boxes of the ``handtrack`` detector
    #: (:mod:`.handtrack`, installed by ``make handtrack``) at or above
    #: ``handtrack_min_score``; each box is shown to the landmark model once (the hand
    #: assumed to come in from the frame's nearest border), else kept as a box-only hand
    #: (``Hand.box_only``, landmarks from :func:`box_hand_landmarks`); scheduled tracking only.
    #: ``off``; ``frames``: on every search frame without a palm hand; ``clips``: only in a
    #: clip where the palm model gave no hand in any frame (tracked again with the boxes)
    handtrack: str = "off"
    handtrack_min_score: float = 0.4
    #: interpreter threads (the machine is shared; one is fastest under load)
    num_threads: int = 1


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -100.0, 100.0)))


class HandLandmarker:
    """Palm detection + hand landmarks on single BGR frames (no tracking between frames:
    keyframes are far apart)."""

    def __init__(self, config: HandLandmarkerConfig | None = None) -> None:
        from ai_edge_litert.interpreter import Interpreter

        self.config = cfg = config or HandLandmarkerConfig()
        for name, table in (("palm_model", PALM_MODELS), ("landmark_model", LANDMARK_MODELS)):
            if getattr(cfg, name) not in table:
                raise ValueError(f"{name} must be one of {sorted(table)}, got {getattr(cfg, name)!r}")
        self._palm = Interpreter(model_path=str(model_file(PALM_MODELS[cfg.palm_model])),
                                 num_threads=cfg.num_threads)
        self._landmark = Interpreter(
            model_path=str(model_file(LANDMARK_MODELS[cfg.landmark_model])),
            num_threads=cfg.num_threads)
        for it in (self._palm, self._landmark):
            it.allocate_tensors()
        self._palm_in = self._palm.get_input_details()[0]["index"]
        outs = {tuple(d["shape"][1:]): d["index"] for d in self._palm.get_output_details()}
        self._palm_boxes, self._palm_scores = outs[(2016, 18)], outs[(2016, 1)]
        self._lm_in = self._landmark.get_input_details()[0]["index"]
        # outputs by name order: landmarks (63), presence (1), handedness (1), world landmarks
        lm_outs = sorted(self._landmark.get_output_details(), key=lambda d: d["name"])
        self._lm_points, self._lm_presence, self._lm_handed = (d["index"] for d in lm_outs[:3])
        self._handtrack = None
        if cfg.handtrack not in HANDTRACK_MODES:
            raise ValueError(f"handtrack must be one of {HANDTRACK_MODES}, got {cfg.handtrack!r}")
        if cfg.handtrack != "off":
            from h2r_pipeline.video_understanding.hoi.handtrack import HandTrackDetector

            self._handtrack = HandTrackDetector(min_score=cfg.handtrack_min_score,
                                                max_hands=cfg.max_hands,
                                                num_threads=cfg.num_threads)
        #: palm / landmark / handtrack model runs since the last :meth:`track` call began
        #: (speed reports)
        self.model_runs = {"palm": 0, "landmark": 0, "handtrack": 0}

    # ----------------------------------------------------------------------------------------
    def palms(self, frame_bgr: np.ndarray) -> list[PalmDetection]:
        """Palm detections of one frame (and of its square tiles), best first, after weighted
        NMS."""
        views = self._views(frame_bgr, whole=True, tiles=self.config.tiles)
        self.model_runs["palm"] += len(views)
        return self._palms_of_views(views)

    def _views(self, frame_bgr: np.ndarray, whole: bool, tiles: bool
               ) -> list[tuple[np.ndarray, int, int]]:
        """(RGB image, x offset, y offset) of the whole frame and/or its square tiles (a wide
        or tall frame: overlapping squares of the short side)."""
        _check_frame(frame_bgr)
        rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
        views = [(rgb, 0, 0)] if whole else []
        h, w = rgb.shape[:2]
        if tiles and max(h, w) > 1.2 * min(h, w):
            side = min(h, w)
            n = int(np.ceil(max(h, w) / side))
            for start in np.linspace(0, max(h, w) - side, n + 1).round().astype(int):
                views.append((rgb[:, start:start + side], int(start), 0) if w > h
                             else (rgb[start:start + side], 0, int(start)))
        return views

    def _half_views(self, frame_bgr: np.ndarray) -> list[tuple[np.ndarray, int, int]]:
        """(RGB square, x offset, y offset) of overlapping squares of half the frame's short
        side (at least 96 pixels), half a side apart, covering the frame."""
        _check_frame(frame_bgr)
        rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        side = min(h, w, max(PALM_INPUT // 2, min(h, w) // 2))
        return [(rgb[y:y + side, x:x + side], x, y) for x, y in half_squares(h, w, side)]

    def _palms_of_views(self, views: list[tuple[np.ndarray, int, int]]) -> list[PalmDetection]:
        cfg = self.config
        boxes, kps, scores = [], [], []
        for view, x0, y0 in views:
            b, k, sc = self._raw_palms(view)
            boxes.append(b + (x0, y0, x0, y0))
            kps.append(k + (x0, y0))
            scores.append(sc)
        if not views:
            return []
        scores = np.concatenate(scores)
        if not len(scores):
            return []
        found = _weighted_nms(np.concatenate(boxes), np.concatenate(kps), scores, cfg.nms_iou)
        return [PalmDetection(b, k, s) for b, k, s in found[:cfg.max_hands]]

    def _raw_palms(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boxes (N, 4), keypoints (N, 7, 2) in pixels of ``rgb`` and scores of the anchors
        above the score threshold (before NMS)."""
        cfg = self.config
        lb, s, ox, oy = _letterbox(rgb, PALM_INPUT)
        self._palm.set_tensor(self._palm_in, (lb.astype(np.float32) / 255.0)[None])
        self._palm.invoke()
        raw = self._palm.get_tensor(self._palm_boxes)[0]
        scores = _sigmoid(self._palm.get_tensor(self._palm_scores)[0, :, 0])
        keep = scores >= cfg.min_palm_score
        raw, scores = raw[keep], scores[keep]
        anchors = palm_anchors()[keep] * PALM_INPUT  # anchor centres in letterbox pixels
        cx, cy = raw[:, 0] + anchors[:, 0], raw[:, 1] + anchors[:, 1]
        bw, bh = raw[:, 2], raw[:, 3]
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
        kps = raw[:, 4:18].reshape(-1, 7, 2) + anchors[:, None, :]
        boxes = (boxes - (ox, oy, ox, oy)) / s
        return boxes, (kps - (ox, oy)) / s, scores

    def hand_region(self, palm: PalmDetection) -> tuple[np.ndarray, float, float]:
        """(centre (2,), side, angle in radians) of the square, rotated hand region of a palm."""
        cfg = self.config
        wrist, middle = palm.keypoints[0], palm.keypoints[2]
        # rotation that turns the wrist -> middle-finger direction to "up" (90 degrees)
        angle = np.pi / 2 - np.arctan2(-(middle[1] - wrist[1]), middle[0] - wrist[0])
        angle = (angle + np.pi) % (2 * np.pi) - np.pi
        x1, y1, x2, y2 = palm.box
        w, h = x2 - x1, y2 - y1
        centre = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
        # shift along the rotated y axis (towards the fingers for a negative shift)
        shift = np.array([-np.sin(angle), np.cos(angle)]) * cfg.roi_shift * h
        centre = centre + shift
        side = max(w, h) * cfg.roi_scale
        return centre, float(side), float(angle)

    def landmarks(self, frame_bgr: np.ndarray, palm: PalmDetection) -> Hand | None:
        """The hand of one palm detection, or None when the landmark model sees no hand there."""
        centre, side, angle = self.hand_region(palm)
        return self._landmarks_counted(frame_bgr, centre, side, angle, palm)

    def landmarks_in_region(self, frame_bgr: np.ndarray, centre: np.ndarray, side: float,
                            angle: float, palm: PalmDetection) -> Hand | None:
        """The hand in a square region (centre, side, rotation that turns the hand upright),
        or None when the landmark model sees no hand there."""
        n = LANDMARK_INPUT
        # affine map from the hand region (rotated by ``angle``) to the n x n model input
        c, s = np.cos(angle), np.sin(angle)
        k = n / side
        m = np.array([[c * k, s * k, 0.0], [-s * k, c * k, 0.0]])
        m[:, 2] = np.array([n / 2, n / 2]) - m[:, :2] @ centre
        rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
        patch = cv2.warpAffine(rgb, m, (n, n), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT)
        self._landmark.set_tensor(self._lm_in, (patch.astype(np.float32) / 255.0)[None])
        self._landmark.invoke()
        presence = float(self._landmark.get_tensor(self._lm_presence).reshape(-1)[0])
        if presence < self.config.min_presence:
            return None
        pts = self._landmark.get_tensor(self._lm_points).reshape(21, 3).astype(np.float64)
        inv = cv2.invertAffineTransform(m)
        xy = pts[:, :2] @ inv[:, :2].T + inv[:, 2]
        z = pts[:, 2] / k
        handed = float(self._landmark.get_tensor(self._lm_handed).reshape(-1)[0])
        return Hand(np.concatenate([xy, z[:, None]], axis=1), presence, handed, palm)

    def __call__(self, frame_bgr: np.ndarray) -> list[Hand]:
        """All hands found in one BGR frame (at most ``max_hands``), best first."""
        hands = [self.landmarks(frame_bgr, p) for p in self.palms(frame_bgr)]
        return [h for h in hands if h is not None]

    def track(self, frames: Sequence[np.ndarray],
              schedule: TrackingSchedule | None = None) -> list[list[Hand]]:
        """The hands of consecutive frames of one clip.

        Without ``schedule`` (the exhaustive way): palms are detected in every frame (and its
        tiles), and a hand of the previous frame that no palm found is looked for again in the
        region its landmarks give (:func:`landmark_region`), as MediaPipe's hand-tracking graph
        does. The palm detector misses hands that hold something, are side-on or motion-blurred
        far more often than the landmark model loses a hand it was shown where to look.

        With a :class:`TrackingSchedule` (the fast way, the physical path's default): see
        :meth:`track_scheduled`."""
        if schedule is not None:
            return self.track_scheduled(frames, schedule)
        self.model_runs = {"palm": 0, "landmark": 0, "handtrack": 0}
        out: list[list[Hand]] = []
        previous: list[Hand] = []
        for frame in frames:
            hands = self(frame)
            for old in previous:
                if len(hands) >= self.config.max_hands:
                    break
                if any(_box_iou(old.box(0.0), h.box(0.0)) > 0.2 for h in hands):
                    continue  # found again by a palm
                centre, side, angle = landmark_region(old)
                found = self._landmarks_counted(frame, centre, side, angle, old.palm)
                if found is not None and not any(_box_iou(found.box(0.0), h.box(0.0)) > 0.2
                                                 for h in hands):
                    hands.append(found)
            out.append(hands)
            previous = hands
        return out

    def track_scheduled(self, frames: Sequence[np.ndarray],
                        schedule: TrackingSchedule) -> list[list[Hand]]:
        """The hands of a clip with far fewer model runs than :meth:`track`.

        The models run on every ``stride``-th frame while the hands hold, on every
        ``search_stride``-th while no hand is seen, on the very next frame after a hand was
        lost or found anew, and on the last frame. There, each hand of the
        last model frame is followed by the landmark model alone, in its landmark region moved
        on by the hand's last step (one landmark run a hand, no palm detection). Palms are
        looked for when a followed hand is lost, when no hand is followed, and every
        ``redetect`` model frames while fewer than ``max_hands`` are followed (a hand that
        comes in). A lost hand is first looked for in a square around where it was (one palm
        run). Otherwise the whole frame is searched first; its square tiles (where small hands
        are larger after the resize) when the whole frame gave nothing and no hand is
        followed, at most every ``tile_every`` model frames. A hand found anew is followed
        backwards (landmark model only) over the frames before it that have no hand, up to
        ``backfill`` frames, so its approach is not lost to the stride. Between two model
        frames a hand followed from one to the other is interpolated landmark by landmark.

        With ``HandLandmarkerConfig.handtrack`` ``frames``, the handtrack boxes are taken on
        every search frame where the palm model gave no hand; with ``clips``, the clip is
        tracked without them first and again with them only when no frame had a hand."""
        mode = self.config.handtrack
        if mode not in HANDTRACK_MODES:
            raise ValueError(f"HandLandmarkerConfig.handtrack must be one of {HANDTRACK_MODES}, "
                             f"got {mode!r}")
        self.model_runs = {"palm": 0, "landmark": 0, "handtrack": 0}
        out = self._track_scheduled(frames, schedule, boxes=mode == "frames")
        if mode == "clips" and not any(out):
            out = self._track_scheduled(frames, schedule, boxes=True)
        return out

    def _track_scheduled(self, frames: Sequence[np.ndarray], schedule: TrackingSchedule,
                         boxes: bool) -> list[list[Hand]]:
        """:meth:`track_scheduled`'s one pass; ``boxes``: the handtrack boxes are taken where
        a search frame's palms gave no hand. Adds to ``model_runs``."""
        cfg = self.config
        n = len(frames)
        if n == 0:
            return []
        stride = max(1, int(schedule.stride))
        out: list[list[Hand]] = [[] for _ in range(n)]
        # followed hands: (hand, its step in landmark-region centres since the last model frame)
        followed: list[tuple[Hand, np.ndarray]] = []
        since_detect = schedule.redetect  # detect on the first model frame
        since_tiles = schedule.tile_every
        prev_step = None
        links: list[tuple[int, Hand]] = []  # (index in the previous model frame's hands, hand)
        prev_box_hands: list[Hand] = []
        t = 0
        while t < n:
            frame = frames[t]
            hands: list[Hand] = []
            links = []
            lost = False
            for k, (old, step) in enumerate(followed):
                centre, side, angle = landmark_region(old)
                found = self._landmarks_counted(frame, centre + step, side, angle, old.palm)
                if found is None and np.any(step):
                    found = self._landmarks_counted(frame, centre, side, angle, old.palm)
                if found is None or any(_box_iou(found.box(0.0), h.box(0.0)) > 0.2
                                        for h in hands):
                    lost = lost or found is None
                    continue
                hands.append(found)
                links.append((k, found))
            since_detect += 1
            since_tiles += 1
            if lost and len(hands) < cfg.max_hands:
                # a followed hand was lost: look for palms in a square around where it was
                # (one palm run; a small hand is larger there than in the whole frame)
                for old, step in followed:
                    if len(hands) >= cfg.max_hands:
                        break
                    centre, side, _ = landmark_region(old)
                    for palm in self._palms_near(frame, centre + step, side, schedule):
                        if any(_box_iou(palm.box, h.box(0.0)) > 0.1 for h in hands):
                            continue
                        found = self._new_hand(frame, palm, hands)
                        if found is not None:
                            hands.append(found)
                            break
            if len(hands) < cfg.max_hands and (not hands or since_detect >= schedule.redetect):
                since_detect = 0
                use_tiles = not hands and since_tiles >= schedule.tile_every
                for palm in self._palms_counted(frame, tiles=False):
                    if len(hands) >= cfg.max_hands:
                        break
                    if any(_box_iou(palm.box, h.box(0.0)) > 0.1 for h in hands):
                        continue
                    found = self._new_hand(frame, palm, hands)
                    if found is not None:
                        hands.append(found)
                if not hands and use_tiles and cfg.tiles:
                    since_tiles = 0
                    for palm in self._palms_counted(frame, tiles=True, whole=False):
                        if len(hands) >= cfg.max_hands:
                            break
                        found = self._new_hand(frame, palm, hands)
                        if found is not None:
                            hands.append(found)
                if not hands and use_tiles and cfg.half_tiles:
                    views = self._half_views(frame)
                    self.model_runs["palm"] += len(views)
                    for palm in self._palms_of_views(views):
                        if len(hands) >= cfg.max_hands:
                            break
                        found = self._new_hand(frame, palm, hands)
                        if found is not None:
                            hands.append(found)
                if not hands and boxes:
                    hands = self.handtrack_hands(frame)
            out[t] = hands
            # a hand found anew: followed backwards over the frames before it where no hand
            # was known (its approach), one landmark run a frame, until it is lost
            linked = {id(f) for _, f in links}
            for h in hands:
                if id(h) in linked or h.box_only:
                    continue
                cur = h
                for u in range(t - 1, max(-1, t - 1 - schedule.backfill), -1):
                    if out[u]:
                        break
                    centre, side, angle = landmark_region(cur)
                    back = self._landmarks_counted(frames[u], centre, side, angle, cur.palm)
                    if back is None:
                        break
                    out[u] = [back]
                    cur = back
            # interpolate the followed hands over the frames between the two model frames
            if prev_step is not None and t - prev_step > 1:
                for k, new in links:
                    old = followed[k][0]
                    for u in range(prev_step + 1, t):
                        a = (u - prev_step) / (t - prev_step)
                        lm = (1 - a) * old.landmarks + a * new.landmarks
                        out[u].append(Hand(lm, min(old.score, new.score), new.handedness,
                                           new.palm, interpolated=True))
                # box-only hands: each joined to the nearest box-only hand of the previous
                # model frame within one box diagonal (they are not followed by the landmark
                # model), and interpolated the same way
                for new in (h for h in hands if h.box_only):
                    near = _nearest_box_hand(new, prev_box_hands)
                    if near is None:
                        continue
                    for u in range(prev_step + 1, t):
                        a = (u - prev_step) / (t - prev_step)
                        lm = (1 - a) * near.landmarks + a * new.landmarks
                        out[u].append(Hand(lm, min(near.score, new.score), 0.5, new.palm,
                                           interpolated=True, box_only=True))
            prev_box_hands = [h for h in hands if h.box_only]
            # each hand's next step: how far its region moved since the last model frame
            nxt = []
            for h in (h for h in hands if not h.box_only):
                link = next((k for k, f in links if f is h), None)
                if link is None:
                    nxt.append((h, np.zeros(2)))
                else:
                    c_old = landmark_region(followed[link][0])[0]
                    c_new = landmark_region(h)[0]
                    nxt.append((h, c_new - c_old))
            followed = nxt
            prev_step = t
            # the next model frame: ``stride`` on while every hand held (or none is seen),
            # the very next frame after a hand was lost or found anew (it moves fast, or the
            # detector just caught it); always the last frame
            # (box-only hands are not followed: while only they are seen, every ``stride``-th
            # frame is a model frame)
            seen = [h for h in hands if not h.box_only]
            steady = not lost and len(links) == len(seen)
            if not seen and not lost:
                step = stride if hands else max(1, int(schedule.search_stride))
            else:
                step = stride if steady else 1
            t = n - 1 if t < n - 1 and t + step >= n else t + step
        return out

    def handtrack_hands(self, frame_bgr: np.ndarray) -> list[Hand]:
        """Hands from the second detector's boxes (``HandLandmarkerConfig.handtrack``): each box
        shown once to the landmark model, turned as a hand that comes in from the frame's
        nearest border would be; a box the landmark model does not verify becomes a box-only
        hand (template landmarks in the box, its score the detector's)."""
        if self._handtrack is None:
            raise RuntimeError("HandLandmarkerConfig.handtrack is 'off'")
        self.model_runs["handtrack"] += 1
        out: list[Hand] = []
        for det in self._handtrack(frame_bgr):
            lm = box_hand_landmarks(det.box, frame_bgr.shape[:2])
            kps = np.zeros((7, 2))
            kps[0], kps[2] = lm[0, :2], lm[9, :2]  # wrist, middle-finger base (hand_region's)
            palm = PalmDetection(np.asarray(det.box, float), kps, det.score)
            x1, y1, x2, y2 = det.box
            wrist, middle = lm[0, :2], lm[9, :2]
            angle = np.pi / 2 - np.arctan2(-(middle[1] - wrist[1]), middle[0] - wrist[0])
            angle = float((angle + np.pi) % (2 * np.pi) - np.pi)
            centre = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
            found = self._landmarks_counted(frame_bgr, centre, 1.6 * max(x2 - x1, y2 - y1),
                                            angle, palm)
            hand = found or Hand(lm, det.score, 0.5, palm, box_only=True)
            if not any(_box_iou(hand.box(0.0), h.box(0.0)) > 0.2 for h in out):
                out.append(hand)
        return out

    def _landmarks_counted(self, frame, centre, side, angle, palm) -> Hand | None:
        self.model_runs["landmark"] += 1
        return self.landmarks_in_region(frame, centre, side, angle, palm)

    def _landmark_of_palm(self, frame, palm: PalmDetection) -> Hand | None:
        centre, side, angle = self.hand_region(palm)
        return self._landmarks_counted(frame, centre, side, angle, palm)

    def _new_hand(self, frame, palm: PalmDetection, hands: Sequence[Hand]) -> Hand | None:
        """The hand the landmark model verifies on ``palm``, unless one of ``hands`` (found
        already in this frame) overlaps it by more than IoU 0.2: the same hand seen twice."""
        found = self._landmark_of_palm(frame, palm)
        if found is None or any(_box_iou(found.box(0.0), h.box(0.0)) > 0.2 for h in hands):
            return None
        return found

    def _palms_near(self, frame_bgr: np.ndarray, centre: np.ndarray, side: float,
                    schedule: TrackingSchedule) -> list[PalmDetection]:
        """Palms in a square of ``schedule.near`` x ``side`` (at least the palm model's input
        size, at most the frame's short side) around ``centre``, in frame pixels."""
        h, w = frame_bgr.shape[:2]
        sq = int(min(min(h, w), max(PALM_INPUT, schedule.near * side)))
        x0 = int(np.clip(round(centre[0] - sq / 2), 0, w - sq))
        y0 = int(np.clip(round(centre[1] - sq / 2), 0, h - sq))
        rgb = cv2.cvtColor(frame_bgr[y0:y0 + sq, x0:x0 + sq], cv2.COLOR_BGR2RGB)
        self.model_runs["palm"] += 1
        return self._palms_of_views([(rgb, x0, y0)])

    def _palms_counted(self, frame_bgr: np.ndarray, tiles: bool,
                       whole: bool = True) -> list[PalmDetection]:
        """Palms of the whole frame (``whole``) and/or of its square tiles (``tiles``)."""
        views = self._views(frame_bgr, whole=whole, tiles=tiles)
        self.model_runs["palm"] += len(views)
        return self._palms_of_views(views)


@dataclass(frozen=True)
class TrackingSchedule:
    """How often :meth:`HandLandmarker.track_scheduled` runs the hand models (see there)."""

    #: the models run on every ``stride``-th frame of the clip (and on its last)
    stride: int = 2
    #: palms are looked for every ``redetect`` model frames while fewer than ``max_hands``
    #: hands are followed (and at once when a followed hand is lost or none is followed)
    redetect: int = 4
    #: with no hand followed and none in the whole frame, the tiles are searched at most
    #: every ``tile_every`` model frames
    tile_every: int = 1
    #: a lost hand is looked for in a square this many times its landmark region's side
    near: float = 3.0
    #: a hand found anew is followed back over at most this many frames without a hand
    backfill: int = 4
    #: while no hand is seen, palms are looked for on every ``search_stride``-th frame (a
    #: hand found is followed back over the frames skipped: ``backfill``)
    search_stride: int = 4


#: MediaPipe's landmarks -> next-frame region: the landmarks used for the box, its scale and
#: its shift towards the fingers (in box heights)
_REGION_LANDMARKS = (0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18)
_REGION_SCALE = 2.0
_REGION_SHIFT = -0.1


def landmark_region(hand: Hand) -> tuple[np.ndarray, float, float]:
    """(centre, side, angle) of the square region where a hand seen in one frame is looked for
    in the next: the box of its palm and finger-base landmarks in the hand's own upright frame
    (wrist -> middle of the index, middle and ring finger joints pointing up), grown 2x,
    shifted a tenth of its height towards the fingers (MediaPipe's hand-tracking settings)."""
    xy = hand.landmarks[:, :2]
    wrist = xy[0]
    tip = ((xy[6] + xy[14]) / 2 + xy[10]) / 2
    angle = np.pi / 2 - np.arctan2(-(tip[1] - wrist[1]), tip[0] - wrist[0])
    angle = float((angle + np.pi) % (2 * np.pi) - np.pi)
    pts = xy[list(_REGION_LANDMARKS)]
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, s], [-s, c]])  # frame -> upright hand frame
    up = pts @ rot.T
    lo, hi = up.min(axis=0), up.max(axis=0)
    centre_up = (lo + hi) / 2
    w, h = hi - lo
    centre_up = centre_up + np.array([0.0, _REGION_SHIFT * h])
    centre = centre_up @ rot  # back to the frame (rot is orthonormal)
    return centre, float(max(w, h) * _REGION_SCALE), angle


#: an upright open hand in a unit box (x right, y down): wrist at the bottom middle, the thumb
#: to the left, fingertips along the top (MediaPipe's landmark order)
_HAND_TEMPLATE = np.array(
    [[0.50, 1.00],
     [0.36, 0.88], [0.22, 0.74], [0.12, 0.60], [0.04, 0.46],
     [0.32, 0.52], [0.30, 0.34], [0.29, 0.18], [0.28, 0.03],
     [0.47, 0.50], [0.47, 0.31], [0.47, 0.15], [0.47, 0.00],
     [0.62, 0.52], [0.63, 0.34], [0.64, 0.19], [0.65, 0.05],
     [0.76, 0.56], [0.79, 0.43], [0.81, 0.31], [0.83, 0.20]])


def box_hand_landmarks(box: Sequence[float], shape: tuple[int, int]) -> np.ndarray:
    """(21, 3) landmarks of a hand known only by its box: :data:`_HAND_TEMPLATE` laid into the
    box with the wrist on the box side nearest the frame's border (a hand comes into view from
    there; ties go to the bottom), the fingertips on the opposite side; z is 0."""
    x1, y1, x2, y2 = (float(v) for v in box)
    h, w = shape
    gaps = {"bottom": h - y2, "top": y1, "left": x1, "right": w - x2}
    side = min(("bottom", "top", "left", "right"), key=lambda k: gaps[k])
    u, v = _HAND_TEMPLATE[:, 0], _HAND_TEMPLATE[:, 1]
    bw, bh = x2 - x1, y2 - y1
    if side == "bottom":
        xy = np.stack([x1 + u * bw, y1 + v * bh], axis=1)
    elif side == "top":
        xy = np.stack([x1 + (1 - u) * bw, y2 - v * bh], axis=1)
    elif side == "left":
        xy = np.stack([x2 - v * bw, y1 + u * bh], axis=1)
    else:
        xy = np.stack([x1 + v * bw, y1 + (1 - u) * bh], axis=1)
    return np.concatenate([xy, np.zeros((21, 1))], axis=1)


def _nearest_box_hand(hand: Hand, others: Sequence[Hand]) -> Hand | None:
    """The box-only hand of ``others`` nearest ``hand`` (box centres) within one box diagonal
    of ``hand``, or None."""
    x1, y1, x2, y2 = hand.box(0.0)
    c = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
    diag = float(np.hypot(x2 - x1, y2 - y1))
    best, dist = None, diag
    for o in others:
        a1, b1, a2, b2 = o.box(0.0)
        d = float(np.linalg.norm(np.array([(a1 + a2) / 2, (b1 + b2) / 2]) - c))
        if d <= dist:
            best, dist = o, d
    return best


def half_squares(h: int, w: int, side: int) -> list[tuple[int, int]]:
    """Top-left corners of ``side`` x ``side`` squares at most half a side apart that cover an
    ``h`` x ``w`` frame (one square, the corner, when ``side`` is not below both sides)."""
    side = min(side, h, w)

    def starts(n: int) -> np.ndarray:
        k = int(np.ceil((n - side) / (side / 2))) + 1 if n > side else 1
        return np.unique(np.linspace(0, n - side, k).round().astype(int))

    return [(int(x), int(y)) for y in starts(h) for x in starts(w)]


def _box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _check_frame(frame: np.ndarray) -> None:
    if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] != 3 \
            or frame.dtype != np.uint8:
        raise ValueError(f"expected a BGR uint8 HxWx3 frame, got "
                         f"{getattr(frame, 'dtype', type(frame))} {getattr(frame, 'shape', '')}")


def draw_hands(frame_bgr: np.ndarray, hands: Sequence[Hand]) -> np.ndarray:
    """A copy of the frame with each hand's skeleton and fingertips drawn (for contact sheets)."""
    out = frame_bgr.copy()
    for hand in hands:
        xy = np.round(hand.landmarks[:, :2]).astype(int)
        for a, b in BONES:
            cv2.line(out, tuple(xy[a]), tuple(xy[b]), (0, 255, 0), 1, cv2.LINE_AA)
        for i in FINGERTIPS:
            cv2.circle(out, tuple(xy[i]), 3, (0, 0, 255), -1, cv2.LINE_AA)
    return out
