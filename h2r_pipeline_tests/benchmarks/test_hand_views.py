"""benchmarks/hand_views.py: the palm model's input views map found hands back to the frame,
cover the frame, and find nothing on a frame without a hand (real .tflite models)."""

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "hand_views.py"
_spec = importlib.util.spec_from_file_location("hand_views", _PATH)
hand_views = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hand_views)


@pytest.mark.parametrize("view", ["rot90", "rot180", "rot270"])
def test_a_point_found_in_a_turned_frame_maps_back_to_where_it_was(view):
    h, w = 48, 80
    frame = np.zeros((h, w), np.uint8)
    points = np.array([[3, 5], [70, 40], [0, 0], [79, 47]])
    for i, (x, y) in enumerate(points):
        frame[y, x] = 10 + i
    turned = cv2.rotate(frame, hand_views._ROTATIONS[view])
    found = np.array([[np.argwhere(turned == 10 + i)[0][1], np.argwhere(turned == 10 + i)[0][0]]
                      for i in range(len(points))])
    back = hand_views.unrotate_points(found.astype(float), view, (h, w))
    np.testing.assert_array_equal(back, points)


def test_squares_cover_the_frame_half_a_side_apart():
    h, w, side = 240, 426, 120
    corners = hand_views.squares(h, w, side)
    covered = np.zeros((h, w), bool)
    for x, y in corners:
        assert 0 <= x <= w - side and 0 <= y <= h - side
        covered[y:y + side, x:x + side] = True
    assert covered.all()
    xs = sorted({x for x, _ in corners})
    assert max(np.diff(xs)) <= side / 2 + 1
    assert hand_views.squares(100, 100, 300) == [(0, 0)]  # a side above the frame: the frame


@pytest.fixture(scope="module")
def landmarker():
    return hand_views.HandLandmarker()


def test_every_view_finds_no_hand_on_a_plain_frame_and_a_bad_view_is_named(landmarker):
    rng = np.random.default_rng(0)
    frames = [np.full((240, 400, 3), 128, np.uint8),
              cv2.GaussianBlur(rng.integers(0, 255, (240, 400, 3), dtype=np.uint8), (0, 0), 3)]
    counts, hits = hand_views.clip_views(landmarker, frames)
    assert set(counts) == set(hand_views.VIEWS)
    assert all(s == "00" for s in counts.values()), counts
    assert hits == [] and hand_views.hits_sheet(frames, hits) is None
    with pytest.raises(ValueError, match="view must be one of"):
        hand_views.hands_in_view(landmarker, frames[0], "sideways")
