import numpy as np
import pytest
from ioum_scene import pick_and_place_clip

from h2r_pipeline.video_understanding.detection_metrics import average_precision
from h2r_pipeline.video_understanding.hoi import box_iou
from h2r_pipeline.video_understanding.hoi_classical import ClassicalHOIDetector


@pytest.fixture(scope="module")
def clip():
    return pick_and_place_clip(n=12, seed=0)


def test_classical_detector_finds_hand_moving_and_static_objects(clip):
    frames, idx, truth = clip
    dets = ClassicalHOIDetector().detect(frames, idx)
    assert [d.frame_index for d in dets] == idx
    assert average_precision(dets, truth, "hand") >= 0.9
    assert average_precision(dets, truth, "object") >= 0.9
    # the blue ball never moves and is still detected in every frame
    ball = truth[(truth.label == "blue ball") & (truth.frame_index == 0)].iloc[0]
    ball_box = (ball.x1, ball.y1, ball.x2, ball.y2)
    for d in dets:
        assert max(box_iou(o.box, ball_box) for o in d.objects) > 0.7


def test_classical_detector_flags_contact_only_for_the_held_object(clip):
    frames, idx, truth = clip
    dets = ClassicalHOIDetector().detect(frames, idx)
    carried = dets[5]  # mid-carry: hand holds the red block
    block = truth[(truth.label == "red block") & (truth.frame_index == 5)].iloc[0]
    ball = truth[(truth.label == "blue ball") & (truth.frame_index == 5)].iloc[0]
    flags = {}
    for o, c in zip(carried.objects, carried.contact, strict=True):
        for t in (block, ball):
            if box_iou(o.box, (t.x1, t.y1, t.x2, t.y2)) > 0.5:
                flags[t.label] = c
    assert flags == {"red block": True, "blue ball": False}
    assert not any(dets[0].contact)  # hand still far away in the first frame


def test_classical_detector_works_on_a_coloured_table():
    frames, idx, truth = pick_and_place_clip(n=8, seed=1, table=(70, 110, 90))
    dets = ClassicalHOIDetector().detect(frames, idx)
    assert average_precision(dets, truth, "object") >= 0.8
    assert average_precision(dets, truth, "hand") >= 0.8


def test_classical_detector_rejects_non_bgr_frames():
    with pytest.raises(ValueError, match="BGR uint8"):
        ClassicalHOIDetector().detect([np.zeros((10, 10), np.uint8)], [0])
