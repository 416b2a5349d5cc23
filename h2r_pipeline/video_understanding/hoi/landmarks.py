"""Hand-object detection from pretrained hand landmarks and generic objectness (the default).

A :class:`~h2r_pipeline.video_understanding.hoi.detection.HandObjectDetector` backend that knows no colour
of any scene: hands come from MediaPipe's palm detector + hand-landmark model
(:mod:`.hands`), objects from class-free proposals (:mod:`.objectness`: saliency and change
against the clip median) outside the hand's mask and its forearm (a band from the wrist away
from the fingers), and contact from a proposal reaching the fingertips' neighbourhood (a disc
around each tip, a share of the hand's size). The only colour used is the detected hand's
own, to tell a forearm at the frame's edge from a held object. What moves with the hand and
what receives it is then decided by the object selection's tracks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from h2r_pipeline.video_understanding.hoi.detection import Detection, FrameDetections
from h2r_pipeline.video_understanding.hoi.hands import Hand, HandLandmarker, HandLandmarkerConfig
from h2r_pipeline.video_understanding.objects.objectness import ObjectnessConfig, ObjectProposer


@dataclass(frozen=True)
class LandmarkHOIConfig:
    """Settings of :class:`LandmarkHOIDetector`."""

    #: palms are also looked for in the square tiles of a wide frame: on real-dev's 28 clips
    #: that found hands in 31% rather than 10% of the frames of a whole-body clip
    #: (whirl_cup) and in 14% rather than none of a hand-held one (ssv2_151201)
    hands: HandLandmarkerConfig = field(
        default_factory=lambda: HandLandmarkerConfig(tiles=True))
    objects: ObjectnessConfig = field(default_factory=ObjectnessConfig)
    #: radius of the contact disc around each fingertip, as a share of the hand's box diagonal
    contact_radius: float = 0.25
    #: a proposal touching the image border and the hand, larger than this share of the frame,
    #: with at least ``skin_share`` of its pixels within ``skin_distance`` (Lab) of the hand's
    #: median colour, is the forearm, not an object (a held object reaching the border is kept)
    arm_area: float = 0.04
    skin_distance: float = 25.0
    skin_share: float = 0.4
    #: also keep the forearm out of the proposals: a band from the wrist away from the
    #: fingers to the frame's edge, this many palm widths wide (0 disables it). Without it a
    #: held object and the forearm form one region, dropped as the arm
    forearm_width: float = 1.2


class LandmarkHOIDetector:
    """Hands (MediaPipe landmarks), objects (objectness) and fingertip contact per frame."""

    def __init__(self, config: LandmarkHOIConfig | None = None,
                 landmarker: HandLandmarker | None = None) -> None:
        self.config = config or LandmarkHOIConfig()
        self.landmarker = landmarker or HandLandmarker(self.config.hands)
        self.proposer = ObjectProposer(self.config.objects)
        #: the hands of the last ``detect`` call, per frame (landmarks for pictures and features)
        self.last_hands: list[list[Hand]] = []

    def fit_background(self, frames: Sequence[np.ndarray]) -> LandmarkHOIDetector:
        """Fit the clip median the change cue compares against."""
        self.proposer.fit_background(frames)
        return self

    def detect(self, frames: Sequence[np.ndarray],
               frame_indices: Sequence[int]) -> list[FrameDetections]:
        if len(frames) != len(frame_indices):
            raise ValueError(f"{len(frames)} frames but {len(frame_indices)} frame indices")
        self.last_hands = []
        out = []
        for frame, fi in zip(frames, frame_indices, strict=True):
            hands = self.landmarker(frame)
            self.last_hands.append(hands)
            out.append(self._detect_one(frame, int(fi), hands))
        return out

    def _detect_one(self, frame: np.ndarray, frame_index: int,
                    hands: Sequence[Hand]) -> FrameDetections:
        cfg = self.config
        h, w = frame.shape[:2]
        hand_mask = np.zeros((h, w), bool)
        contact_mask = np.zeros((h, w), np.uint8)
        hand_dets = []
        for hand in hands:
            x1, y1, x2, y2 = hand.box()
            hand_dets.append(Detection("hand", (max(0.0, x1), max(0.0, y1), min(float(w), x2),
                                                min(float(h), y2)), hand.score))
            hand_mask |= hand.mask((h, w))
            r = max(2, round(cfg.contact_radius * float(np.hypot(x2 - x1, y2 - y1))))
            for tip in hand.fingertips:
                cv2.circle(contact_mask, (round(float(tip[0])), round(float(tip[1]))), r, 1, -1)
        near_hand = cv2.dilate(hand_mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        not_object = hand_mask | forearm_mask(hands, (h, w), cfg.forearm_width)
        lab = cv2.cvtColor(frame, cv2.COLOR_BGR2LAB).astype(np.float32) if hands else None
        skin = np.median(lab[hand_mask], axis=0) if lab is not None and hand_mask.any() else None
        objects, contact = [], []
        for box, score, mask in self.proposer.propose(frame, not_object):
            on_border = (box[0] <= 1 or box[1] <= 1 or box[2] >= w - 1 or box[3] >= h - 1)
            if on_border and skin is not None and (mask & near_hand).any() \
                    and mask.mean() > cfg.arm_area \
                    and float(np.mean(np.linalg.norm(lab[mask] - skin, axis=1)
                                      < cfg.skin_distance)) >= cfg.skin_share:
                continue  # the forearm entering the frame
            objects.append(Detection("object", box, score))
            contact.append(bool((mask & contact_mask.astype(bool)).any()))
        return FrameDetections(frame_index, hand_dets, objects, contact)


def forearm_mask(hands: Sequence[Hand], shape: tuple[int, int], width: float) -> np.ndarray:
    """Boolean (H, W) mask of each hand's forearm: a band from the wrist, in the direction away
    from the middle finger's base, to beyond the frame, ``width`` palm widths wide."""
    h, w = shape
    m = np.zeros((h, w), np.uint8)
    if width <= 0:
        return m.astype(bool)
    for hand in hands:
        xy = hand.landmarks[:, :2]
        wrist, base = xy[0], xy[9]
        direction = wrist - base
        norm = float(np.linalg.norm(direction))
        palm = float(np.linalg.norm(xy[5] - xy[17]))
        if norm < 1e-6 or palm < 1e-6:
            continue
        end = wrist + direction / norm * 2.0 * float(np.hypot(h, w))
        cv2.line(m, (round(float(wrist[0])), round(float(wrist[1]))),
                 (round(float(end[0])), round(float(end[1]))), 1,
                 max(1, round(width * palm)))
    return m.astype(bool)
