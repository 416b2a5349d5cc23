"""Segmenting the touched object, its relation where it rests, and its colour, on drawn
images whose object the test knows."""

import numpy as np
import pytest

from h2r_pipeline.video_understanding.objects import object_track as ot


def scene(rng):
    """A grey textured table with a yellow box at (60..100, 40..70)."""
    img = np.clip(150 + rng.integers(-12, 13, size=(120, 160, 1)), 0, 255).repeat(3, axis=2)
    img = img.astype(np.uint8)
    img[40:70, 60:100] = (30, 210, 230)  # BGR yellow
    return img


def test_grabcut_segments_the_object_under_the_fingertips():
    img = scene(np.random.default_rng(0))
    tips = np.array([[70, 72], [80, 71], [90, 72]])  # touching the box's lower edge
    box, mask = ot.segment_object(img, tips, hand_diag=40.0)
    assert box == pytest.approx((60, 40, 100, 70), abs=3)
    assert mask.shape == (round(box[3] - box[1]), round(box[2] - box[0]))
    assert mask.mean() > 0.8


def test_a_changed_region_near_the_fingertips_is_the_object():
    img = scene(np.random.default_rng(1))
    changed = np.zeros(img.shape[:2], bool)
    changed[42:66, 64:96] = True  # what differs between before and after the visit
    changed[5:15, 5:15] = True  # a change far from the hand
    box, _ = ot.segment_object(img, np.array([[80, 70]]), 40.0, changed=changed)
    assert box == pytest.approx((64, 42, 96, 66), abs=1)


def test_rest_relation_reads_in_on_and_beside_from_the_end_geometry():
    tray = (50.0, 50.0, 150.0, 100.0)
    assert ot.rest_relation((90, 65, 110, 85), tray) == "in"
    assert ot.rest_relation((90, 45, 110, 70), (80, 68, 120, 100)) == "on"  # stacked
    assert ot.rest_relation((160, 60, 180, 90), tray) == "beside"


def test_colour_is_read_from_the_object_pixels_not_its_background():
    img = scene(np.random.default_rng(2))
    # a crop mostly of grey table around a small yellow object
    box = (40.0, 20.0, 120.0, 90.0)
    mask = np.zeros((70, 80), bool)
    mask[20:50, 20:60] = True  # the box's own pixels inside the crop
    assert ot.mask_colour(img, box, mask)[0][0] == "yellow"


def test_an_object_not_seen_at_rest_after_the_hand_touched_it_went_with_the_hand():
    box = (60.0, 40.0, 100.0, 70.0)
    eye = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    hand = (70.0, 65.0, 110.0, 120.0)  # over the box's lower edge
    track = ot.ObjectTrack(0, box, np.ones((30, 40), bool), boxes=[box] * 6,
                           scores=[1.0, 0.9, 0.8, 0.0, 0.0, 0.0], held=[False] * 6)
    hands = [None, hand, hand, None, None, None]
    facts = ot.track_facts(track, [eye] * 6, hands)
    assert facts.vanished and facts.ends_in_hand and not facts.displaced
    # seen at rest again after the hand left: it stayed
    track.scores = [1.0, 0.9, 0.8, 0.0, 0.9, 0.9]
    facts = ot.track_facts(track, [eye] * 6, hands)
    assert not facts.vanished and not facts.ends_in_hand


def test_the_segment_does_not_depend_on_what_drew_random_numbers_before_it():
    """GrabCut starts its colour models from OpenCV's global random generator; a clip's
    segment is the same whatever ran before it in the batch (on this low-contrast block the
    unseeded GrabCut gave five different boxes for six generator states)."""
    import cv2

    from h2r_pipeline_tests.video_understanding.actions.test_physical_interaction import textured

    rng = np.random.default_rng(0)
    img = textured((180, 240), (150, 150, 150), 60, rng)
    img[49:71, 109:131] = textured((22, 22), (120, 140, 170), 80, rng)
    tips = np.array([[110, 72], [120, 71], [130, 72]])
    found = set()
    for k in range(6):
        cv2.setRNGSeed(100 + k)  # what ran before: other clips' segments, other code
        cv2.randu(np.zeros((10, 10)), 0, 1)
        out = ot.segment_object(img, tips, hand_diag=44.0)
        found.add(None if out is None else (out[0], out[1].tobytes()))
    assert len(found) == 1
