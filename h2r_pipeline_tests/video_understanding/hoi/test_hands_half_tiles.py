"""HandLandmarkerConfig.half_tiles: scheduled tracking's last search, squares of half the short
side that cover the frame, run only when the whole frame and its tiles gave no hand."""

import cv2
import numpy as np

from h2r_pipeline.video_understanding.hoi.hands import (
    HandLandmarker,
    HandLandmarkerConfig,
    TrackingSchedule,
    half_squares,
)


def test_half_views_cover_the_frame_with_squares_of_half_its_short_side():
    lm = HandLandmarker(HandLandmarkerConfig(half_tiles=True))
    frame = np.zeros((354, 640, 3), np.uint8)
    frame[:, :, 0] = np.arange(640, dtype=np.uint8)[None] // 3  # blue ramp: BGR -> RGB checked
    views = lm._half_views(frame)
    covered = np.zeros(frame.shape[:2], bool)
    for rgb, x, y in views:
        assert rgb.shape[:2] == (177, 177)
        np.testing.assert_array_equal(rgb[..., 2], frame[y:y + 177, x:x + 177, 0])
        covered[y:y + 177, x:x + 177] = True
    assert covered.all() and len(views) == 7 * 3
    # a frame whose half side is below 96 pixels: 96-pixel squares; a tiny frame: itself
    assert {v[0].shape[0] for v in lm._half_views(np.zeros((150, 300, 3), np.uint8))} == {96}
    assert half_squares(50, 50, 96) == [(0, 0)]
    assert half_squares(50, 60, 96) == [(0, 0), (10, 0)]  # the short side, both ends


def test_scheduled_tracking_reaches_the_half_squares_only_when_they_are_on():
    rng = np.random.default_rng(1)
    frames = [cv2.GaussianBlur(rng.integers(0, 255, (240, 426, 3), dtype=np.uint8), (0, 0), 3)
              for _ in range(9)]
    schedule = TrackingSchedule()
    runs = {}
    for half in (False, True):
        lm = HandLandmarker(HandLandmarkerConfig(tiles=True, half_tiles=half))
        hands = lm.track_scheduled(frames, schedule)
        assert all(h == [] for h in hands)
        runs[half] = lm.model_runs["palm"]
    # searched frames 0, 4, 8: whole + 3 tiles each, and with half_tiles 7 x 3 squares more
    assert runs[False] == 3 * 4
    assert runs[True] == 3 * (4 + 21)
