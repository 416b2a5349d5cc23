"""HandLandmarkerConfig.handtrack: the second hand source of scheduled tracking (handtrack
boxes where the palm model finds no hand), box-only hands and their template landmarks."""

import numpy as np
import pytest

from h2r_pipeline.video_understanding.hoi.hands import (
    FINGERTIPS,
    WRIST,
    Hand,
    HandLandmarker,
    HandLandmarkerConfig,
    PalmDetection,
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
    lm = HandLandmarker(HandLandmarkerConfig(tiles=True))
    lm.config = HandLandmarkerConfig(tiles=True, handtrack="frames")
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
    lm = HandLandmarker(HandLandmarkerConfig(tiles=True, handtrack="frames"))
    hands = lm.track_scheduled(frames, TrackingSchedule())
    assert all(h == [] for h in hands)
    assert lm.model_runs["handtrack"] == 3  # the search frames 0, 4, 8


def test_handtrack_off_loads_no_second_model():
    lm = HandLandmarker(HandLandmarkerConfig())
    assert lm._handtrack is None
    with pytest.raises(RuntimeError, match="handtrack is 'off'"):
        lm.handtrack_hands(np.zeros((10, 10, 3), np.uint8))


class _PalmAt(HandLandmarker):
    """Scripted palm + landmark models: a hand the palm model finds on frame ``at`` only (none
    when ``at`` is None) and the landmark model confirms in any region on frames >= ``at``;
    the handtrack stand-in sees a box on every frame. Each frame's pixels hold its index."""

    def __init__(self, at, mode):
        self.config = HandLandmarkerConfig(tiles=True, handtrack=mode)
        self.model_runs = {}
        self.at = at
        self._handtrack = _Boxes([(300.0, 420.0)] * 40)

    def _hand(self):
        lm = box_hand_landmarks((250, 300, 350, 420), (480, 640))
        kps = np.zeros((7, 2))
        kps[0], kps[2] = lm[0, :2], lm[9, :2]
        return Hand(lm, 0.9, 0.9, PalmDetection(np.array([260, 330, 340, 410.0]), kps, 0.9))

    def _palms_of_views(self, views):
        t = int(views[0][0][0, 0, 0])
        return [self._hand().palm] if t == self.at else []

    def landmarks_in_region(self, frame_bgr, centre, side, angle, palm):
        t = int(frame_bgr[0, 0, 0])
        return self._hand() if self.at is not None and t >= self.at else None


def test_clips_mode_takes_the_boxes_only_in_a_clip_without_any_palm_hand():
    frames = [np.full((480, 640, 3), t, np.uint8) for t in range(12)]
    schedule = TrackingSchedule()
    # a palm hand on frame 4: the boxes are not taken in ``clips`` mode, they are in ``frames``
    with_palm = _PalmAt(4, "clips")
    out = with_palm.track_scheduled(frames, schedule)
    assert not any(h.box_only for hands in out for h in hands) and any(out)
    assert with_palm.model_runs["handtrack"] == 0
    frames_mode = _PalmAt(4, "frames")
    out = frames_mode.track_scheduled(frames, schedule)
    assert out[0] and out[0][0].box_only  # frame 0: no palm yet, a box
    # no palm hand anywhere: tracked again with the boxes
    none = _PalmAt(None, "clips")
    out = none.track_scheduled(frames, schedule)
    assert all(hands and hands[0].box_only for hands in out)
    assert none.model_runs["handtrack"] > 0


def test_an_unknown_handtrack_mode_is_refused():
    with pytest.raises(ValueError, match="handtrack must be one of"):
        HandLandmarker(HandLandmarkerConfig(handtrack="always"))
