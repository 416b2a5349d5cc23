import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.video_understanding.hoi.detection import Detection, FrameDetections
from h2r_pipeline.video_understanding.hoi.detection_metrics import average_precision


def _truth(rows):
    return pd.DataFrame(rows, columns=["frame_index", "kind", "x1", "y1", "x2", "y2"])


def test_average_precision_perfect_missing_and_false_positives():
    truth = _truth([(0, "object", 0, 0, 10, 10), (1, "object", 20, 20, 30, 30)])
    hit0 = Detection("object", (0, 0, 10, 10), 0.9)
    hit1 = Detection("object", (20, 20, 30, 30), 0.8)
    miss = Detection("object", (50, 50, 60, 60), 0.95)
    perfect = [FrameDetections(0, [], [hit0], [False]), FrameDetections(1, [], [hit1], [False])]
    assert average_precision(perfect, truth, "object") == pytest.approx(1.0)
    half = [FrameDetections(0, [], [hit0], [False]), FrameDetections(1, [], [], [])]
    assert average_precision(half, truth, "object") == pytest.approx(0.5)
    # a low-scored false positive after all hits costs nothing; a top-scored one does
    low_fp = [FrameDetections(0, [], [hit0, Detection("object", (50, 50, 60, 60), 0.1)],
                              [False, False]), FrameDetections(1, [], [hit1], [False])]
    assert average_precision(low_fp, truth, "object") == pytest.approx(1.0)
    high_fp = [FrameDetections(0, [], [hit0, miss], [False, False]),
               FrameDetections(1, [], [hit1], [False])]
    # precision at recall 0.5 and 1.0 is 2/3 after the leading false positive
    assert average_precision(high_fp, truth, "object") == pytest.approx(2 / 3)
    # a duplicate of a matched box is a false positive
    dup = [FrameDetections(0, [], [hit0, Detection("object", (0, 0, 10, 10), 0.95)],
                           [False, False]), FrameDetections(1, [], [hit1], [False])]
    assert average_precision(dup, truth, "object") == pytest.approx(0.5 + 0.5 * 2 / 3)
    assert np.isnan(average_precision(perfect, truth, "hand"))


def test_average_precision_over_several_videos():
    truth = _truth([(0, "hand", 0, 0, 10, 10), (0, "hand", 0, 0, 10, 10)])
    truth["video_id"] = ["a", "b"]
    pred = {"a": [FrameDetections(0, [Detection("hand", (0, 0, 10, 10), 0.9)], [], [])],
            "b": [FrameDetections(0, [Detection("hand", (30, 30, 40, 40), 0.9)], [], [])]}
    assert average_precision(pred, truth, "hand") == pytest.approx(0.5)
