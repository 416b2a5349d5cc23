import cv2
import numpy as np
import pytest

from h2r_pipeline.video_understanding.hoi.classical import ClassicalHOIDetector
from h2r_pipeline.video_understanding.hoi.detection import (
    Detection,
    FrameDetections,
    box_iou,
)
from h2r_pipeline.video_understanding.objects.object_selection import (
    LAPLACIAN_KERNEL,
    RoleConfig,
    SelectionConfig,
    blur_score,
    box_gap,
    classify_roles,
    hand_gaps,
    hand_overlap,
    laplacian_response,
    select_objects,
    track_objects,
)
from h2r_pipeline_tests.video_understanding.ioum_scene import pick_and_place_clip


@pytest.fixture(scope="module")
def clip():
    frames, idx, truth = pick_and_place_clip(n=12, seed=0)
    return frames, idx, truth, ClassicalHOIDetector().detect(frames, idx)


def _truth_box(truth, label, frame=0):
    r = truth[(truth.label == label) & (truth.frame_index == frame)].iloc[0]
    return (r.x1, r.y1, r.x2, r.y2)


def test_laplacian_is_the_eq8_kernel_slid_over_the_crop():
    assert LAPLACIAN_KERNEL.tolist() == [[0, 1, 0], [1, -4, 1], [0, 1, 0]]
    img = np.zeros((5, 5), np.uint8)
    img[2, 2] = 10
    r = laplacian_response(img)
    assert r[2, 2] == -40 and r[1, 2] == 10 and r[2, 1] == 10 and r[1, 1] == 0
    flat = np.full((6, 6), 77, np.uint8)
    assert blur_score(flat) == 0.0


def test_blurring_a_crop_lowers_its_laplacian_variance():
    rng = np.random.default_rng(0)
    sharp = rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)
    blurred = cv2.GaussianBlur(sharp, (7, 7), 2.0)
    assert blur_score(sharp) > 5 * blur_score(blurred)


def test_hand_overlap_disjoint_nested_partial_and_union_of_hands():
    obj = (0, 0, 10, 10)
    assert hand_overlap(obj, []) == 0.0
    assert hand_overlap(obj, [(20, 20, 30, 30)]) == 0.0
    assert hand_overlap(obj, [(-5, -5, 15, 15)]) == pytest.approx(1.0)  # hand covers object
    assert hand_overlap(obj, [(2, 2, 4, 4)]) == pytest.approx(0.04)  # hand inside object
    assert hand_overlap(obj, [(5, 0, 15, 10)]) == pytest.approx(0.5)
    # two overlapping hands: union is 0..7 x 0..10 = 70, not 50 + 50
    assert hand_overlap(obj, [(0, 0, 5, 10), (2, 0, 7, 10)]) == pytest.approx(0.7)
    # corner format with non-square boxes (width != height) and float coordinates
    assert hand_overlap((10, 20, 30, 25), [(25.5, 0, 100, 100)]) == pytest.approx(4.5 / 20)
    with pytest.raises(ValueError, match="no area"):
        hand_overlap((3, 3, 3, 8), [])


def test_tracker_follows_the_carried_object_through_its_arc(clip):
    frames, idx, truth, dets = clip
    tracks = track_objects(dets)
    block0 = _truth_box(truth, "red block", 0)
    block_track = max(tracks, key=lambda t: box_iou(t.boxes[0], block0))
    assert len(block_track) == len(idx)
    last = _truth_box(truth, "red block", idx[-1])
    assert box_iou(block_track.boxes[-1], last) > 0.7
    assert block_track.centroids.shape == (len(idx), 2)


def test_roles_pickable_moves_with_hand_placeable_receives_it(clip):
    frames, idx, truth, dets = clip
    tracks = track_objects(dets)
    roles = classify_roles(tracks)
    labels = {}
    for t in tracks:
        for name in ("red block", "yellow bowl", "blue ball"):
            if box_iou(t.boxes[0], _truth_box(truth, name, t.frame_indices[0])) > 0.7:
                labels[name] = roles[t.track_id]
    assert labels == {"red block": "pickable", "yellow bowl": "placeable", "blue ball": "other"}


def test_reach_without_motion_makes_the_touched_object_pickable():
    a, b = Detection("object", (0, 0, 10, 10), 0.9), Detection("object", (50, 50, 60, 60), 0.9)
    hand = Detection("hand", (8, 8, 20, 40), 0.9)
    dets = [FrameDetections(i, [hand] if i > 0 else [], [a, b], [i > 0, False]) for i in range(3)]
    roles = classify_roles(track_objects(dets))
    assert sorted(roles.values()) == ["pickable", "placeable"]
    assert roles[0] == "pickable"


def test_the_touched_object_beats_a_jittering_proposal_that_moved_further():
    # a small strip at the frame border jumps by several of its own diagonals (noise on real
    # footage); the glass the fingertips touch is lifted by one diagonal
    glass = [(100, 100, 140, 160), (100, 60, 140, 120), (100, 40, 140, 100)]
    strip = [(0, 100, 10, 110), (0, 120, 10, 130), (0, 140, 10, 150)]
    hand = Detection("hand", (120, 40, 180, 160), 0.9)
    dets = [FrameDetections(i, [hand], [Detection("object", glass[i], 0.9),
                                        Detection("object", strip[i], 0.9)], [True, False])
            for i in range(3)]
    tracks = track_objects(dets)
    assert len(tracks) == 2
    assert classify_roles(tracks)[0] == "pickable"
    # the paper's order (motion first) takes the strip
    paper = classify_roles(tracks, RoleConfig(contact_first=False))
    assert paper[1] == "pickable"


def test_with_nothing_moved_or_touched_the_object_nearest_the_hand_is_pickable():
    # a reach whose touch fell between keyframes: the hand stops 4 px short of the cup
    cup, far = Detection("object", (40, 40, 60, 60), 0.9), Detection("object", (150, 40, 170, 60), 0.9)
    hands = [[], [Detection("hand", (0, 30, 30, 70), 0.9)], [Detection("hand", (10, 30, 36, 70), 0.9)]]
    dets = [FrameDetections(i, hands[i], [cup, far], [False, False]) for i in range(3)]
    tracks = track_objects(dets)
    gaps = hand_gaps(tracks, dets)
    assert gaps[0] == pytest.approx(4 / np.hypot(20, 20))
    assert gaps[1] == pytest.approx(114 / np.hypot(20, 20))
    assert classify_roles(tracks, gaps=gaps)[0] == "pickable"
    frames = [np.full((80, 200, 3), 128, np.uint8)] * 3
    assert [s.role for s in select_objects(frames, dets)][0] == "pickable"
    # the paper's rule: no pickable, so no command
    assert "pickable" not in classify_roles(tracks, RoleConfig(near_hand=None), gaps).values()
    # nor when the hand never came within a box diagonal of anything
    assert "pickable" not in classify_roles(tracks, RoleConfig(near_hand=0.1), gaps).values()
    assert box_gap((0, 0, 10, 10), (5, 5, 20, 20)) == 0.0
    assert box_gap((0, 0, 10, 10), (13, 14, 20, 20)) == 5.0


def test_no_objects_selects_nothing():
    frame = np.zeros((20, 20, 3), np.uint8)
    assert select_objects([frame], [FrameDetections(0, [], [], [])]) == []


def test_selection_prefers_sharp_unoccluded_instance():
    rng = np.random.default_rng(0)
    base = np.full((60, 60, 3), 128, np.uint8)
    tex = rng.integers(0, 255, (20, 20, 3), dtype=np.uint8)
    frames = []
    for k in range(3):
        f = base.copy()
        f[20:40, 20:40] = tex if k != 1 else cv2.GaussianBlur(tex, (9, 9), 3)
        frames.append(f)
    obj = Detection("object", (20, 20, 40, 40), 0.9)
    hands = [[Detection("hand", (20, 20, 40, 35), 0.9)], [], []]  # frame 0 occluded, 1 blurred
    dets = [FrameDetections(i, hands[i], [obj], [bool(hands[i])]) for i in range(3)]
    tracks = track_objects(dets)
    # make the single track pickable by touching: frames 0 has contact
    assert classify_roles(tracks)[0] == "pickable"
    sel = select_objects(frames, dets)
    assert [s.role for s in sel] == ["pickable"]
    assert sel[0].frame_index == 2 and sel[0].overlap == 0.0
    assert 0.0 <= sel[0].score <= 1.0
    assert sel[0].crop.shape[2] == 3


def test_select_objects_on_clip_and_ablation_takes_first_detections(clip):
    frames, idx, truth, dets = clip
    sel = select_objects(frames, dets)
    assert [s.role for s in sel] == ["pickable", "placeable"]
    block = _truth_box(truth, "red block", sel[0].frame_index)
    assert box_iou(sel[0].box, block) > 0.7
    bowl = _truth_box(truth, "yellow bowl", sel[1].frame_index)
    assert box_iou(sel[1].box, bowl) > 0.7
    ab = select_objects(frames, dets, SelectionConfig(enabled=False))
    assert [s.role for s in ab] == ["pickable", "placeable"]
    assert ab[0].frame_index == idx[0]
    assert ab[0].box == dets[0].objects[0].box and ab[1].box == dets[0].objects[1].box
    with pytest.raises(ValueError, match="frames but"):
        select_objects(frames[:2], dets)


def test_tracker_solves_the_assignment_instead_of_taking_the_best_pair_first():
    """Two side-by-side boxes shift right by 4 px. Taking the highest IoU first would give the
    right track the left box (IoU 0.82) and leave the left track the far one; the assignment
    of least total cost keeps each track on its own object."""
    from h2r_pipeline.video_understanding.objects.object_selection import track_objects

    def frame(i, boxes):
        return FrameDetections(i, [], [Detection("object", b, 0.9) for b in boxes],
                               [False] * len(boxes))

    tracks = track_objects([frame(0, [(0, 0, 10, 10), (5, 0, 15, 10)]),
                            frame(1, [(4, 0, 14, 10), (8, 0, 18, 10)])])
    assert [t.boxes for t in tracks] == [[(0, 0, 10, 10), (4, 0, 14, 10)],
                                         [(5, 0, 15, 10), (8, 0, 18, 10)]]
