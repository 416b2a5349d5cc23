import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.video_understanding.actions import hand_trajectory as ht
from h2r_pipeline.vocabulary import ACTION_NAMES


def _path(dx: float, dy: float, present=None, size=20.0, start=(100.0, 100.0)):
    """Hand boxes moving by (dx, dy) pixels per sampled frame; None where not ``present``."""
    present = present if present is not None else [True] * ht.FRAMES
    out = []
    for i, p in enumerate(present):
        cx, cy = start[0] + dx * i, start[1] + dy * i
        out.append((cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2) if p else None)
    return out


def test_sample_positions_are_evenly_spaced_and_cover_the_clip():
    assert ht.sample_positions(15) == [0, 2, 4, 6, 8, 10, 12, 14]
    assert ht.sample_positions(3) == [0, 0, 1, 1, 1, 1, 2, 2]
    with pytest.raises(ValueError, match="at least one frame"):
        ht.sample_positions(0)


def test_a_rising_hand_has_negative_y_offsets_in_hand_sizes():
    f = ht.trajectory_features(_path(0, -10), 320, 240)
    present, dx, dy, size = np.split(f, 4)
    assert present.tolist() == [1.0] * ht.FRAMES
    np.testing.assert_allclose(dx, 0, atol=1e-9)
    # 10 px a frame with a 20 px hand: half a hand size a frame, upwards
    np.testing.assert_allclose(dy, -0.5 * np.arange(ht.FRAMES), atol=1e-6)
    np.testing.assert_allclose(size, 1.0)


def test_frames_without_a_hand_take_the_nearest_sighting_and_no_hand_is_all_zero():
    present = [False, True, True, False, False, True, True, False]
    f = ht.trajectory_features(_path(10, 0, present), 320, 240)
    p, dx, _, _ = np.split(f, 4)
    assert p.tolist() == [float(v) for v in present]
    # offsets are from the first sighting (frame 1); frame 0 copies frame 1, frame 7 frame 6
    assert dx[0] == 0.0 and dx[1] == 0.0
    assert dx[7] == pytest.approx(dx[6]) and dx[6] > dx[5] > 0
    assert not ht.trajectory_features([None] * ht.FRAMES, 320, 240).any()


def test_features_refuse_a_wrong_number_of_frames_or_an_empty_frame():
    with pytest.raises(ValueError, match="expected 8 boxes"):
        ht.trajectory_features(_path(0, 0)[:5], 320, 240)
    with pytest.raises(ValueError, match="frame size"):
        ht.trajectory_features(_path(0, 0), 0, 240)


def test_truth_boxes_read_the_visible_hand_of_a_rendered_batch():
    rows = [{"video_id": "v", "frame_index": i, "kind": "hand", "x1": i, "y1": 0.0,
             "x2": i + 10.0, "y2": 10.0, "visible": i % 2 == 0} for i in range(15)]
    rows.append({"video_id": "v", "frame_index": 0, "kind": "object", "x1": 0.0, "y1": 0.0,
                 "x2": 1.0, "y2": 1.0, "visible": True})
    boxes = ht.truth_hand_boxes(pd.DataFrame(rows), "v", 15)
    assert boxes[0] == (0.0, 0.0, 10.0, 10.0) and boxes[1] == (2.0, 0.0, 12.0, 10.0)
    assert len(boxes) == ht.FRAMES and all(b is not None for b in boxes)  # even frames only
    odd = ht.truth_hand_boxes(pd.DataFrame(rows), "v", 8)  # positions 0..7: odd ones hidden
    assert [b is None for b in odd] == [i % 2 == 1 for i in range(8)]


def test_the_classifier_learns_directions_and_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    moves = {"pick": (0, -8), "push_left": (-8, 0), "push_right": (8, 0), "reach": (0, 0)}
    x, y = [], []
    for action, (dx, dy) in moves.items():
        for _ in range(20):
            jitter = rng.normal(0, 1.5, 2)
            x.append(ht.trajectory_features(_path(dx + jitter[0], dy + jitter[1]), 320, 240))
            y.append(action)
    model = ht.TrajectoryClassifier.fit(np.array(x), y, ht.TrajectoryConfig(epochs=300))
    test = {a: ht.trajectory_features(_path(*d), 320, 240) for a, d in moves.items()}
    p = model.probabilities(np.array(list(test.values())))
    assert p.shape == (4, len(ACTION_NAMES))
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)
    assert [ACTION_NAMES[i] for i in p.argmax(axis=1)] == list(moves)
    model.save(tmp_path / "traj.pt")
    again = ht.TrajectoryClassifier.load(tmp_path / "traj.pt")
    np.testing.assert_allclose(again.probabilities(np.array(list(test.values()))), p, atol=1e-6)


def test_fit_refuses_unknown_actions_and_mismatched_shapes():
    x = np.zeros((2, ht.N_FEATURES))
    with pytest.raises(ValueError, match="unknown actions"):
        ht.TrajectoryClassifier.fit(x, ["pick", "juggle"])
    with pytest.raises(ValueError, match="one label each"):
        ht.TrajectoryClassifier.fit(x, ["pick"])


def test_fuse_is_the_normalised_weighted_product():
    a = np.array([[0.6, 0.4], [0.5, 0.5]])
    b = np.array([[0.2, 0.8], [0.9, 0.1]])
    np.testing.assert_allclose(ht.fuse(a, b, 0.0), a)
    f = ht.fuse(a, b, 1.0)
    want = a * b / (a * b).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(f, want)
    assert f[0].argmax() == 1  # the trajectory overrules a weak TSM preference
    with pytest.raises(ValueError, match=">= 0"):
        ht.fuse(a, b, -1.0)
    with pytest.raises(ValueError, match="shapes"):
        ht.fuse(a, b[:, :1], 1.0)
