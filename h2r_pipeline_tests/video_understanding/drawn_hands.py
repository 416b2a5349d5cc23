"""Hands given as the tracker would give them, for tests on drawn frames (MediaPipe does not find
a drawn hand): 21 landmarks the test knows, so a rule's input is exact."""

import numpy as np

from h2r_pipeline.video_understanding.hoi.hands import Hand, PalmDetection


def upright_hand(cx: float, tip_y: float, size: float) -> Hand:
    """A hand pointing up: fingertips at ``tip_y``, the wrist ``size`` pixels below."""
    wrist = np.array([cx, tip_y + size])
    pts = [wrist]
    for k in range(1, 5):  # thumb, out to the left
        pts.append(wrist + np.array([-0.12 * size * k, -0.15 * size * k]))
    for dx in (-0.18, -0.06, 0.06, 0.18):  # index, middle, ring, pinky
        for k in range(4):
            pts.append(np.array([cx + dx * size, tip_y + size * (0.55 - 0.55 * k / 3)]))
    lm = np.concatenate([np.array(pts), np.zeros((21, 1))], axis=1)
    palm = PalmDetection(np.array([cx - 10, tip_y + 20, cx + 10, tip_y + size]),
                         np.zeros((7, 2)), 0.9)
    return Hand(lm, 0.9, 0.9, palm)
