import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.video_understanding.hoi.detection import (
    Detection,
    FrameDetections,
    box_iou,
    box_iou_matrix,
    crop,
    detections_from_records,
)


def test_box_iou_of_corner_boxes():
    assert box_iou((0, 0, 10, 10), (0, 0, 10, 10)) == pytest.approx(1.0)
    assert box_iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert box_iou((0, 0, 10, 10), (20, 20, 30, 30)) == 0.0


def test_crop_pads_and_clips_to_frame():
    frame = np.arange(100 * 80 * 3, dtype=np.uint32).reshape(100, 80, 3).astype(np.uint8)
    c = crop(frame, (10, 20, 30, 60), pad=0.1)
    assert c.shape == (48, 24, 3)
    assert crop(frame, (-5, -5, 10, 10), pad=0.0).shape == (10, 10, 3)
    with pytest.raises(ValueError, match="outside"):
        crop(frame, (200, 200, 210, 210))


def test_detection_records_round_trip():
    d = [FrameDetections(3, [Detection("hand", (1, 2, 3, 4), 0.7)],
                         [Detection("object", (5, 6, 7, 8), 0.6)], [True])]
    back = detections_from_records(pd.DataFrame(d[0].to_records()))
    assert back == d
    with pytest.raises(ValueError, match="contact flags"):
        FrameDetections(0, [], [Detection("object", (0, 0, 1, 1), 1.0)], [])


def test_box_iou_matrix_is_pairwise_and_zero_for_empty_boxes():
    m = box_iou_matrix([(0, 0, 10, 10), (0, 0, 0, 0)], [(0, 0, 10, 10), (5, 0, 15, 10), (0, 0, 0, 0)])
    assert m.shape == (2, 3) and isinstance(m, np.ndarray)
    assert m[0].tolist() == pytest.approx([1.0, 50 / 150, 0.0])
    assert m[1].tolist() == [0.0, 0.0, 0.0]  # no area at all: 0, not NaN
