import numpy as np
import pytest

from h2r_pipeline.video_understanding.hoi.classical import ClassicalHOIConfig, ClassicalHOIDetector
from h2r_pipeline.video_understanding.hoi.detection_metrics import average_precision
from h2r_pipeline.video_understanding.objects.interacted_objects import (
    LazyFrames,
    detect_interactions,
)
from h2r_pipeline_tests.video_understanding.ioum_scene import pick_and_place_clip


class Counting:
    """A loader that records which items were read."""

    def __init__(self, frames):
        self.frames = frames
        self.reads: list[int] = []

    def __call__(self, i: int) -> np.ndarray:
        self.reads.append(i)
        return self.frames[i]


def test_lazy_frames_read_only_what_is_used_and_keep_a_bounded_cache():
    frames = [np.full((4, 4, 3), i, np.uint8) for i in range(10)]
    load = Counting(frames)
    lazy = LazyFrames(list(range(10)), load, cache=2)
    assert len(lazy) == 10 and load.reads == []
    assert lazy[3][0, 0, 0] == 3 and lazy[-1][0, 0, 0] == 9
    assert lazy[3] is lazy[3]  # cached
    assert load.reads == [3, 9]
    lazy[5]  # evicts the least recently used (9)
    lazy[9]
    assert load.reads == [3, 9, 5, 9]
    assert [f[0, 0, 0] for f in lazy[1:4]] == [1, 2, 3]
    with pytest.raises(IndexError, match="frame 10 of a 10-frame clip"):
        lazy[10]


def test_detection_on_a_lazy_clip_equals_a_loaded_clip_and_reads_few_frames():
    frames, indices, _ = pick_and_place_clip(n=40, seed=3)
    positions = [10, 20, 30]
    eager = detect_interactions(ClassicalHOIDetector(), frames, indices, positions)
    load = Counting(frames)
    lazy = detect_interactions(ClassicalHOIDetector(), LazyFrames(list(range(40)), load),
                               indices, positions)
    assert [d.to_records() for d in lazy] == [d.to_records() for d in eager]
    assert len(set(load.reads)) <= ClassicalHOIConfig().background_frames + len(positions)


def test_classical_detector_on_frames_over_twice_the_working_size():
    # 480x360 takes the two-step (exact 2x, then area) reduction to the 192-px working size
    frames, indices, truth = pick_and_place_clip(n=12, size=(480, 360), seed=0)
    det = ClassicalHOIDetector()
    dets = det.fit_background(frames).detect(frames, indices)
    assert det._background.shape[:2] == (144, 192)
    assert average_precision(dets, truth, "hand") > 0.8
    assert average_precision(dets, truth, "object") > 0.5
