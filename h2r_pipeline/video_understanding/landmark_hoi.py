"""Hand-object detection from pretrained hand landmarks and generic objectness (the default).

A :class:`~h2r_pipeline.video_understanding.hoi.HandObjectDetector` backend that knows no colour
of any scene: hands come from MediaPipe's palm detector + hand-landmark model
(:mod:`.hands`), objects from class-free proposals (:mod:`.objectness`: saliency and change
against the clip median) outside the hand's mask, and contact from a proposal reaching the
fingertips' neighbourhood (a disc around each tip, a share of the hand's size). What moves
with the hand and what receives it is then decided by the object selection's tracks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from h2r_pipeline.video_understanding.hands import Hand, HandLandmarker, HandLandmarkerConfig
from h2r_pipeline.video_understanding.hoi import Detection, FrameDetections
from h2r_pipeline.video_understanding.objectness import ObjectnessConfig, ObjectProposer


@dataclass(frozen=True)
class LandmarkHOIConfig:
    """Settings of :class:`LandmarkHOIDetector`."""

    hands: HandLandmarkerConfig = field(default_factory=HandLandmarkerConfig)
    objects: ObjectnessConfig = field(default_factory=ObjectnessConfig)
    #: radius of the contact disc around each fingertip, as a share of the hand's box diagonal
    contact_radius: float = 0.25
    #: a proposal touching the image border and the hand, larger than this share of the frame,
    #: is the forearm, not an object
    arm_area: float = 0.04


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
        objects, contact = [], []
        for box, score, mask in self.proposer.propose(frame, hand_mask):
            on_border = (box[0] <= 1 or box[1] <= 1 or box[2] >= w - 1 or box[3] >= h - 1)
            if on_border and (mask & near_hand).any() and mask.mean() > cfg.arm_area:
                continue  # the forearm entering the frame
            objects.append(Detection("object", box, score))
            contact.append(bool((mask & contact_mask.astype(bool)).any()))
        return FrameDetections(frame_index, hand_dets, objects, contact)
