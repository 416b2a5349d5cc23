"""HandLandmarkerConfig.handtrack: the second hand source of scheduled tracking (handtrack
boxes where the palm model finds no hand), box-only hands and their template landmarks."""

import numpy as np
import pytest

from h2r_pipeline.video_understanding.hoi.hands import (
    FINGERTIPS,
    WRIST,
    HandLandmarker,
    HandLandmarkerConfig,
    TrackingSchedule,
    box_hand_landmarks,
)
from h2r_pipeline.video_understanding.hoi.handtrack import HandBox


@pytest.mark.parametrize(("box", "wrist_side"), [
    ((200, 380, 300, 480), "bottom"),   # touches the bottom border
    ((250, 0, 330, 90), "top"),
    ((0, 200, 90, 260), "left"),
    ((560, 100, 640, 170), "right"),
])
def test_box_hand_landmarks_put_the_wrist_at_the_nearest_border(box, wrist_side):
    lm = box_hand_landmarks(box, (480, 640))
    x1, y1, x2, y2 = box
    assert lm.shape == (21, 3)
    xy = lm[:, :2]
    assert (xy[:, 0] >= x1 - 1e-9).all() and (xy[:, 0] <= x2 + 1e-9).all()
    assert (xy[:, 1] >= y1 - 1e-9).all() and (xy[:, 1] <= y2 + 1e-9).all()
    wrist, tips = xy[WRIST], xy[list(FINGERTIPS[1:])].mean(axis=0)
    axis = {"bottom": (0, -1), "top": (0, 1), "left": (1, 0), "right": (-1, 0)}[wrist_side]
    # the fingers point away from the wrist's border, most of the box's length
    length = (y2 - y1) if wrist_side in ("bottom", "top") else (x2 - x1)
    assert np.dot(tips - wrist, axis) > 0.8 * length


class _Boxes:
    """A stand-in for the handtrack detector: one box moving right, seen on every frame."""

    def __init__(self, path):
        self.path = path

    def __call__(self, frame):
        t = int(frame[0, 0, 0])
        cx, cy = self.path[t]
        return [HandBox(np.array([cx - 30, cy - 40, cx + 30, cy + 40.0]), 0.6, "fist")]


def test_box_only_hands_fill_the_frames_where_no_palm_is_found():
    n = 13
    path = [(150.0 + 10 * t, 400.0) for t in range(n)]
    frames = [np.full((480, 640, 3), t, np.uint8) for t in range(n)]
    lm = HandLandmarker(HandLandmarkerConfig(tiles=True, handtrack=False))
    lm.config = HandLandmarkerConfig(tiles=True, handtrack=True)
    lm._handtrack = _Boxes(path)
    out = lm.track_scheduled(frames, TrackingSchedule(stride=2))
    # plain frames: no palm, no hand for the landmark model; the boxes give a hand in every
    # frame: found on the model frames (every 2nd), interpolated between
    assert all(len(h) == 1 and h[0].box_only for h in out)
    for t, hands in enumerate(out):
        np.testing.assert_allclose(hands[0].landmarks[:, :2].mean(axis=0)[0],
                                   box_hand_landmarks((path[t][0] - 30, 360, path[t][0] + 30, 440),
                                                      (480, 640))[:, 0].mean(), atol=1e-6)
        assert hands[0].interpolated == (t % 2 == 1)
    assert lm.model_runs["handtrack"] == (n + 1) // 2
    # each box was shown to the landmark model once
    assert lm.model_runs["landmark"] == (n + 1) // 2


def test_the_installed_handtrack_model_runs_in_the_schedule_and_finds_nothing_on_plain_frames():
    frames = [np.full((240, 426, 3), (120, 140, 160), np.uint8) for _ in range(9)]
    lm = HandLandmarker(HandLandmarkerConfig(tiles=True, handtrack=True))
    hands = lm.track_scheduled(frames, TrackingSchedule())
    assert all(h == [] for h in hands)
    assert lm.model_runs["handtrack"] == 3  # the search frames 0, 4, 8


def test_handtrack_off_loads_no_second_model():
    lm = HandLandmarker(HandLandmarkerConfig())
    assert lm._handtrack is None
    with pytest.raises(RuntimeError, match="handtrack is off"):
        lm.handtrack_hands(np.zeros((10, 10, 3), np.uint8))
