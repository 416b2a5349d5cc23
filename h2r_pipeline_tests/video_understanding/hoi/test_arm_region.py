"""The hand and arm kept out of the touched object, on drawn frames: a table, a sleeve from the
bottom edge to the wrist, a bare hand whose 21 landmarks the test knows, and a block at the
fingertips (MediaPipe does not find a drawn hand, so the hand is given as the tracker would)."""

import cv2
import numpy as np

from h2r_pipeline.video_understanding.hoi.arm_region import (
    ArmRegionConfig,
    hand_and_arm_mask,
    hand_hull_mask,
)
from h2r_pipeline.video_understanding.hoi.hands import Hand
from h2r_pipeline_tests.video_understanding.drawn_hands import upright_hand as drawn_upright_hand

W, H = 320, 240
TABLE = (120, 150, 170)
SLEEVE = (150, 60, 30)
SKIN = (140, 170, 215)
BLOCK = (40, 40, 200)


def upright_hand(cx: float, tip_y: float, size: float = 60.0) -> Hand:
    """The drawn upright hand at this test's size."""
    return drawn_upright_hand(cx, tip_y, size)


def scene(bare_wrist: bool):
    """(frame, hand, sleeve mask, block mask): the arm rises from the bottom edge, a little
    off the landmarks' wrist direction, as a foreshortened arm often is."""
    frame = np.full((H, W, 3), TABLE, np.uint8)
    # shading across the table, as a light gives it
    frame = np.clip(frame.astype(np.int16) + np.linspace(-20, 20, W)[None, :, None], 0, 255
                    ).astype(np.uint8)
    hand = upright_hand(160, 70)
    wrist = hand.landmarks[0, :2]
    sleeve = np.zeros((H, W), np.uint8)
    start = (wrist + np.array([0, 18])) if bare_wrist else wrist
    cv2.line(sleeve, (int(start[0]), int(start[1])), (200, H + 20), 1, 34)
    frame[sleeve > 0] = SLEEVE
    if bare_wrist:
        skin = np.zeros((H, W), np.uint8)
        cv2.line(skin, (int(wrist[0]), int(wrist[1])), (int(start[0]), int(start[1])), 1, 28)
        frame[skin > 0] = SKIN
        sleeve |= skin
    palm = np.round(hand.landmarks[[0, 1, 5, 9, 13, 17], :2]).astype(np.int32)
    cv2.fillConvexPoly(frame, cv2.convexHull(palm), SKIN)
    for a, b in ((5, 8), (9, 12), (13, 16), (17, 20), (1, 4)):
        pa, pb = hand.landmarks[a, :2], hand.landmarks[b, :2]
        cv2.line(frame, (int(pa[0]), int(pa[1])), (int(pb[0]), int(pb[1])), SKIN, 9)
    block = np.zeros((H, W), np.uint8)
    cv2.rectangle(block, (135, 30), (185, 62), 1, -1)
    block &= ~hand_hull_mask(hand, (H, W)).astype(np.uint8)
    frame[block > 0] = BLOCK
    return frame, hand, sleeve.astype(bool) & ~hand_hull_mask(hand, (H, W)), block.astype(bool)


def test_the_sleeve_joined_to_the_wrist_is_kept_out_and_the_touched_block_is_not():
    for bare in (False, True):
        frame, hand, sleeve, block = scene(bare)
        m = hand_and_arm_mask(frame, [hand])
        assert m[sleeve].mean() > 0.85, bare  # less the blurred seams between colours
        assert m[block].mean() < 0.05, bare
        # the whole hand is inside its grown hull, fingers and all
        assert m[np.all(frame == SKIN, axis=2)].mean() > 0.95


def test_a_block_behind_the_wrist_that_does_not_leave_the_frame_is_not_the_arm():
    frame, hand, _, _ = scene(False)
    frame[:] = TABLE
    # no sleeve: a block lies just behind the wrist instead
    wrist = hand.landmarks[0, :2].astype(int)
    frame[wrist[1] + 14:wrist[1] + 50, wrist[0] - 20:wrist[0] + 20] = BLOCK
    m = hand_and_arm_mask(frame, [hand])
    assert m[wrist[1] + 25:wrist[1] + 50, wrist[0] - 20:wrist[0] + 20].mean() < 0.05


def test_no_hand_keeps_nothing_out_and_a_tight_width_limit_drops_the_arm():
    frame, hand, sleeve, _ = scene(False)
    assert not hand_and_arm_mask(frame, []).any()
    narrow = hand_and_arm_mask(frame, [hand], ArmRegionConfig(max_width=0.2))
    assert narrow[sleeve].mean() < 0.1
