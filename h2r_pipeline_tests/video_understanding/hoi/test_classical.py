import cv2
import numpy as np
import pytest

from h2r_pipeline.video_understanding.hoi.classical import ClassicalHOIConfig, ClassicalHOIDetector
from h2r_pipeline.video_understanding.hoi.detection import box_iou
from h2r_pipeline.video_understanding.hoi.detection_metrics import average_precision
from h2r_pipeline_tests.video_understanding.ioum_scene import pick_and_place_clip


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


def _sleeve_clip(n: int = 10, size=(240, 180)):
    """A hand swinging up and down about its wrist on a grey table, its dark-blue sleeve from
    the wrist to the right edge never moving (so it is in the median background, too small
    to be a surface), and a red block."""
    from h2r_pipeline_tests.video_understanding.ioum_scene import SKIN_BGR, TABLE_BGR

    w, h = size
    rng = np.random.default_rng(3)
    frames = []
    for i in range(n):
        img = np.full((h, w, 3), TABLE_BGR, np.uint8)
        img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        cv2.rectangle(img, (40, 130), (62, 152), (30, 30, 215), -1)  # the red block
        cv2.rectangle(img, (180, 79), (w - 1, 91), (90, 40, 20), -1)  # the sleeve
        cy = int(85 + 36 * np.sin(2 * np.pi * i / n))
        cv2.line(img, (150, cy), (182, 85), SKIN_BGR, 10)  # the wrist
        cv2.ellipse(img, (146, cy), (14, 11), 0, 0, 360, SKIN_BGR, -1)  # the hand
        frames.append(img)
    return frames, list(range(n))


def test_a_still_sleeve_reaching_the_border_is_not_an_object():
    frames, idx = _sleeve_clip()
    sleeve = (180.0, 79.0, 240.0, 92.0)
    block = (40.0, 130.0, 63.0, 153.0)

    def on_sleeve(dets):
        return [o.box for d in dets for o in d.objects if box_iou(o.box, sleeve) > 0.3]

    old = ClassicalHOIDetector(ClassicalHOIConfig(still_arm=False)).detect(frames, idx)
    assert len(on_sleeve(old)) == len(frames)  # without the rule the sleeve is an object
    dets = ClassicalHOIDetector().detect(frames, idx)
    assert not on_sleeve(dets)
    for d in dets:
        assert d.hands and max(box_iou(h.box, sleeve) for h in d.hands) < 0.05  # not the hand
        assert len(d.objects) == 1 and box_iou(d.objects[0].box, block) > 0.7


def test_a_small_frame_is_enlarged_so_a_thin_object_survives_the_openings():
    from h2r_pipeline_tests.video_understanding.ioum_scene import SKIN_BGR, TABLE_BGR

    rng = np.random.default_rng(5)
    frames = []
    for i in range(8):
        img = np.full((120, 160, 3), TABLE_BGR, np.uint8)
        img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
        cv2.rectangle(img, (40, 30), (41, 51), (30, 30, 215), -1)  # a spoon, 2 px wide
        cv2.ellipse(img, (100 + 5 * i, 85), (9, 7), 0, 0, 360, SKIN_BGR, -1)
        cv2.rectangle(img, (95 + 5 * i, 85), (105 + 5 * i, 119), SKIN_BGR, -1)
        frames.append(img)
    idx = list(range(8))
    spoon = (40.0, 30.0, 42.0, 52.0)
    native = ClassicalHOIDetector(ClassicalHOIConfig(upscale_small=False)).detect(frames, idx)
    assert not any(box_iou(o.box, spoon) > 0.5 for d in native for o in d.objects)
    dets = ClassicalHOIDetector().detect(frames, idx)
    for d in dets:  # boxes come back in the frame's own pixels
        assert max(box_iou(o.box, spoon) for o in d.objects) > 0.5
        assert d.hands and all(h.box[2] <= 160 and h.box[3] <= 120 for h in d.hands)
