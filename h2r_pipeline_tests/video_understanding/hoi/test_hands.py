"""MediaPipe palm detection + hand landmarks (real .tflite files) and the landmarks HOI backend,
on frames the synthetic renderer draws (TinyRenderer: no EGL context in the test process)."""

import cv2
import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.synthetic import SynthConfig, generate_batch
from h2r_pipeline.video_understanding.hoi import hands as hands_mod
from h2r_pipeline.video_understanding.hoi.hands import (
    FINGERTIPS,
    Hand,
    HandLandmarker,
    PalmDetection,
    _weighted_nms,
    palm_anchors,
)
from h2r_pipeline.video_understanding.hoi.landmarks import LandmarkHOIDetector
from h2r_pipeline.video_understanding.objects.objectness import ObjectProposer, spectral_residual


@pytest.fixture(scope="module")
def landmarker():
    return HandLandmarker()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Frames and hand truth of a rendered reach/pick video whose hand the model finds
    (measured: seed 3, video 1, 640x480 at 10 fps)."""
    out = tmp_path_factory.mktemp("render")
    generate_batch(out, SynthConfig(n_videos=2, seed=3, size=(640, 480), fps=10, duration_s=3.0,
                                    renderer="tiny"))
    truth = pd.read_parquet(out / "frame_truth.parquet")
    vid = pd.read_csv(out / "annotations.csv")["video_id"].iloc[1]  # ids are scoped to the batch
    assert vid.endswith("demo_0003_0001"), vid
    cap = cv2.VideoCapture(str(out / f"{vid}.mp4"))
    frames = []
    while True:
        ok, im = cap.read()
        if not ok:
            break
        frames.append(im)
    hand = truth[(truth["video_id"] == vid) & (truth["kind"] == "hand")].set_index("frame_index")
    return frames, hand


def test_palm_anchors_follow_the_ssd_layout():
    a = palm_anchors()
    assert a.shape == (2016, 2)
    # 24x24 grid, two anchors a cell, row-major; then a 12x12 grid with six a cell
    np.testing.assert_allclose(a[0], [0.5 / 24, 0.5 / 24])
    np.testing.assert_allclose(a[1], a[0])
    np.testing.assert_allclose(a[2], [1.5 / 24, 0.5 / 24])
    np.testing.assert_allclose(a[2 * 24], [0.5 / 24, 1.5 / 24])
    np.testing.assert_allclose(a[1152:1158], np.tile([0.5 / 12, 0.5 / 12], (6, 1)))
    np.testing.assert_allclose(a[-1], [11.5 / 12, 11.5 / 12])


def test_weighted_nms_merges_overlaps_and_keeps_separate_boxes():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    kps = np.zeros((3, 7, 2))
    kps[1] += 2.0
    scores = np.array([0.9, 0.3, 0.6])
    out = _weighted_nms(boxes, kps, scores, 0.3)
    assert len(out) == 2
    box, kp, score = out[0]
    assert score == 0.9
    np.testing.assert_allclose(box, [0.25, 0, 10.25, 10])  # score-weighted mean
    np.testing.assert_allclose(kp, 0.5)
    np.testing.assert_allclose(out[1][0], boxes[2])


def test_no_hand_on_a_plain_table(landmarker):
    frame = np.full((480, 640, 3), (120, 140, 160), np.uint8)
    cv2.rectangle(frame, (200, 200), (260, 260), (30, 30, 200), -1)
    assert landmarker(frame) == []


def test_hands_found_in_rendered_frames_lie_on_the_rendered_hand(rendered, landmarker):
    frames, truth = rendered
    found, inside = 0, 0
    for i, frame in enumerate(frames):
        hands = landmarker(frame)
        visible = i in truth.index and bool(truth.loc[i, "visible"])
        if not visible:
            assert hands == [], f"frame {i}: a hand found where none is rendered"
            continue
        x1, y1, x2, y2 = truth.loc[i, ["x1", "y1", "x2", "y2"]].astype(float)
        for h in hands:
            found += 1
            assert h.landmarks.shape == (21, 3) and h.fingertips.shape == (5, 2)
            cx, cy = np.mean(h.landmarks[:, :2], axis=0)
            inside += x1 - 10 <= cx <= x2 + 10 and y1 - 10 <= cy <= y2 + 10
    # measured: the model finds the rendered (cartoon) hand in a few frames of this video only
    assert found >= 2
    assert inside == found


def test_landmarks_follow_a_mirrored_frame(rendered, landmarker):
    """The crop/rotation maths: mirroring the frame mirrors the landmarks."""
    frames, _ = rendered
    best = max(frames, key=lambda f: max((h.score for h in landmarker(f)), default=0.0))
    (a,) = landmarker(best)[:1]
    mirrored = landmarker(np.ascontiguousarray(best[:, ::-1]))
    assert mirrored, "no hand in the mirrored frame"
    b = mirrored[0]
    w = best.shape[1]
    size = float(np.ptp(a.landmarks[:, 0]) + np.ptp(a.landmarks[:, 1]))
    err = np.abs((w - 1 - b.landmarks[:, 0]) - a.landmarks[:, 0]).mean()
    err += np.abs(b.landmarks[:, 1] - a.landmarks[:, 1]).mean()
    # the model is not exactly mirror-symmetric (measured: 13 px on a 76 px hand); a wrong
    # rotation or crop mapping misplaces the points by about the hand's size
    assert err < 0.25 * size


def test_landmark_backend_reports_hands_objects_and_fingertip_contact(rendered):
    frames, truth = rendered
    det = LandmarkHOIDetector()
    det.fit_background(frames)
    idx = list(range(len(frames)))
    dets = det.detect(frames, idx)
    assert [d.frame_index for d in dets] == idx
    assert sum(len(d.hands) for d in dets) >= 2
    assert all(len(d.objects) == len(d.contact) for d in dets)
    assert any(d.objects for d in dets)
    # contact only where a hand is
    assert all(not any(d.contact) for d in dets if not d.hands)


def test_contact_from_fingertips_touching_a_proposal():
    frame = np.full((240, 320, 3), 170, np.uint8)
    cv2.rectangle(frame, (150, 100), (190, 140), (20, 20, 20), -1)  # a dark object
    cv2.rectangle(frame, (20, 20), (50, 50), (20, 20, 20), -1)  # another, far from the hand
    pts = np.zeros((21, 3))
    pts[:, 0] = np.linspace(90, 140, 21)
    pts[:, 1] = np.linspace(150, 120, 21)
    palm = PalmDetection(np.array([90, 120, 140, 150.0]), np.zeros((7, 2)), 0.9)
    hand = Hand(pts, 0.9, 0.5, palm)
    det = LandmarkHOIDetector(landmarker=object())  # the landmarker is not called here
    fd = det._detect_one(frame, 0, [hand])
    assert len(fd.hands) == 1
    touching = [o.box for o, c in zip(fd.objects, fd.contact, strict=True) if c]
    far = [o.box for o, c in zip(fd.objects, fd.contact, strict=True) if not c]
    assert any(b[0] <= 155 and b[2] >= 185 for b in touching)
    assert any(b[0] <= 25 and b[2] >= 45 for b in far)


def _upright_hand(wrist=(160.0, 170.0), palm=30.0, finger=45.0) -> Hand:
    """21 landmarks of an open hand pointing up: wrist, finger bases a palm above it."""
    wx, wy = wrist
    pts = np.zeros((21, 3))
    pts[0, :2] = wrist
    pts[1:5, 0] = np.linspace(wx - palm / 2, wx - palm, 4)  # thumb, to the left
    pts[1:5, 1] = np.linspace(wy - 5, wy - palm, 4)
    for f, base in enumerate((5, 9, 13, 17)):
        x = wx - palm / 2 + f * palm / 3
        pts[base:base + 4, 0] = x
        pts[base:base + 4, 1] = np.linspace(wy - palm, wy - palm - finger, 4)
    box = np.array([wx - palm, wy - palm - finger, wx + palm / 2, wy])
    return Hand(pts, 0.9, 0.5, PalmDetection(box, np.zeros((7, 2)), 0.9))


def test_the_forearm_is_not_an_object_but_a_held_object_at_the_frame_edge_is():
    skin, dark = (120, 150, 200), (30, 30, 30)
    empty = np.full((240, 320, 3), 170, np.uint8)
    frame = empty.copy()
    hand = _upright_hand()
    cv2.rectangle(frame, (146, 165), (174, 239), skin, -1)  # the forearm, from the bottom edge
    cv2.rectangle(frame, (178, 110), (230, 239), dark, -1)  # held beside the hand, to the edge
    frame[hand.mask(frame.shape[:2])] = skin
    det = LandmarkHOIDetector(landmarker=object()).fit_background([empty] * 5)
    fd = det._detect_one(frame, 0, [hand])

    def covers(b, region):
        return b[0] <= region[0] and b[1] <= region[1] and b[2] >= region[2] and b[3] >= region[3]

    def centred_in(b, region):
        cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
        return region[0] <= cx <= region[2] and region[1] <= cy <= region[3]

    obj, arm = (182, 114, 226, 236), (146, 165, 174, 239)
    boxes = [o.box for o in fd.objects]
    assert any(covers(b, obj) for b in boxes), boxes
    assert not any(covers(b, (150, 170, 170, 235)) for b in boxes), boxes
    assert not any(centred_in(b, arm) for b in boxes), boxes
    # the forearm band is what keeps the arm out: without it the forearm is in a proposal
    from h2r_pipeline.video_understanding.hoi.landmarks import LandmarkHOIConfig

    bare = LandmarkHOIDetector(LandmarkHOIConfig(forearm_width=0.0),
                               landmarker=object()).fit_background([empty] * 5)
    bare_boxes = [o.box for o in bare._detect_one(frame, 0, [hand]).objects]
    assert any(covers(b, (150, 170, 170, 235)) for b in bare_boxes), bare_boxes
    # and a wide skin-coloured forearm alone at the edge is still dropped by its colour
    arm_only = empty.copy()
    cv2.rectangle(arm_only, (130, 165), (190, 239), skin, -1)
    arm_only[hand.mask(frame.shape[:2])] = skin
    left = [o.box for o in bare._detect_one(arm_only, 0, [hand]).objects]
    assert not any(covers(b, (150, 170, 170, 235)) for b in left), left


def test_proposals_cover_an_object_that_appeared_on_the_table():
    table = np.full((120, 160, 3), (120, 140, 160), np.uint8)
    with_object = table.copy()
    cv2.rectangle(with_object, (100, 40), (120, 60), (200, 60, 30), -1)
    prop = ObjectProposer().fit_background([table] * 5)
    boxes = [b for b, _, _ in prop.propose(with_object)]
    assert any(b[0] <= 101 and b[2] >= 119 and b[1] <= 41 and b[3] >= 59 for b in boxes)
    sal = spectral_residual(cv2.cvtColor(with_object, cv2.COLOR_BGR2GRAY))
    assert sal.shape == (120, 160) and 0.0 <= sal.min() and sal.max() == pytest.approx(1.0)


def test_missing_model_wheel_names_the_install_step(monkeypatch):
    monkeypatch.setattr(hands_mod, "MEDIAPIPE_DIST", "no-such-wheel-h2r")
    with pytest.raises(FileNotFoundError, match="make venv"):
        hands_mod.model_file(hands_mod.PALM_MODELS["full"])


def test_fingertip_indices():
    assert FINGERTIPS == (4, 8, 12, 16, 20)


def test_tracking_follows_the_hand_between_detections(rendered, landmarker):
    """Followed from frame to frame, the hand is found in at least the frames the palm
    detector finds it in, and where the renderer's truth has a hand box the tracked hand
    lies on it."""
    frames, hand = rendered
    single = [bool(landmarker(f)) for f in frames]
    tracked = landmarker.track(frames)
    assert sum(bool(h) for h in tracked) >= sum(single) > 0
    for i, hands in enumerate(tracked):
        if hands and i in hand.index:
            t = hand.loc[i]
            t = t.iloc[0] if getattr(t, "ndim", 1) > 1 else t
            cx, cy = hands[0].landmarks[:, :2].mean(axis=0)
            pad = 0.5 * max(t["x2"] - t["x1"], t["y2"] - t["y1"])
            assert t["x1"] - pad <= cx <= t["x2"] + pad and t["y1"] - pad <= cy <= t["y2"] + pad


class _ScriptedModels(hands_mod.HandLandmarker):
    """The tracking schedule over scripted models: one hand whose centre moves along a known
    straight line; the landmark model finds it in any region that holds its centre, the palm
    detector only from frame ``palm_from`` on (before, it is blurred, say). Each frame's
    pixels hold its index."""

    def __init__(self, path, palm_from: int) -> None:  # no model files needed
        self.config = hands_mod.HandLandmarkerConfig(tiles=True)
        self.model_runs = {"palm": 0, "landmark": 0}
        self.path, self.palm_from = path, palm_from

    def _hand_at(self, t: int) -> Hand:
        cx, cy = self.path[t]
        lm = np.zeros((21, 3))
        lm[:, 0] = cx + np.linspace(-20, 20, 21)
        lm[:, 1] = cy + np.linspace(25, -25, 21)  # wrist (0) below, fingertips above
        palm = PalmDetection(np.array([cx - 15, cy - 15, cx + 15, cy + 15]),
                             np.array([[cx, cy + 20], [cx, cy], [cx, cy - 20]] + [[cx, cy]] * 4,
                                      float), 0.9)
        return Hand(lm, 0.9, 0.9, palm)

    def landmarks_in_region(self, frame_bgr, centre, side, angle, palm):
        t = int(frame_bgr[0, 0, 0])
        c = np.array(self.path[t])
        return self._hand_at(t) if np.all(np.abs(c - centre) <= side / 2) else None

    def _palms_of_views(self, views):
        t = int(views[0][0][0, 0, 0])
        cx, cy = self.path[t]
        seen = any(x0 <= cx < x0 + v.shape[1] and y0 <= cy < y0 + v.shape[0]
                   for v, x0, y0 in views)
        return [self._hand_at(t).palm] if t >= self.palm_from and seen else []


def test_scheduled_tracking_follows_backfills_and_interpolates():
    n = 21
    path = [(100.0 + 12 * t, 300.0 - 6 * t) for t in range(n)]
    frames = [np.full((480, 640, 3), t, np.uint8) for t in range(n)]
    models = _ScriptedModels(path, palm_from=6)
    out = models.track(frames, hands_mod.TrackingSchedule(stride=2, redetect=4, backfill=4,
                                                          search_stride=2))
    found = [bool(h) for h in out]
    # found by a palm at frame 6 (a model frame), followed back over the 4 frames before it
    assert found == [False, False] + [True] * (n - 2)
    for t in range(2, n):  # every hand where it truly is, model frames and in-between alike
        np.testing.assert_allclose(out[t][0].landmarks[:, :2].mean(axis=0), path[t], atol=1e-6)
    # far fewer runs than palms (and tiles) on every frame: the palm detector runs on the
    # model frames before the hand is found and now and then for a second hand
    assert models.model_runs["palm"] <= 4 * 4 + 4
    assert models.model_runs["landmark"] <= n


def test_scheduled_tracking_looks_near_a_lost_hand():
    """A hand the landmark model loses (it jumps) is found again by a palm search in a square
    around where it was, not only by the whole frame or the tiles."""
    n = 9
    path = [(300.0, 240.0)] * 4 + [(340.0, 240.0)] * 5
    frames = [np.full((480, 640, 3), t, np.uint8) for t in range(n)]
    models = _ScriptedModels(path, palm_from=0)
    near = []
    orig = models._palms_of_views

    def spy(views):
        near.append(len(views) == 1 and views[0][0].shape[:2] != (480, 640))
        return orig(views)

    models._palms_of_views = spy
    lost = models.landmarks_in_region

    def jumpy(frame_bgr, centre, side, angle, palm):  # a region follows no jump
        t = int(frame_bgr[0, 0, 0])
        return lost(frame_bgr, centre, side, angle, palm) if path[t] == path[max(0, t - 2)] \
            or abs(centre[0] - path[t][0]) < 5 else None

    models.landmarks_in_region = jumpy
    out = models.track(frames, hands_mod.TrackingSchedule(stride=2, redetect=100))
    assert all(out[t] for t in range(0, n, 2))
    assert any(near), "the lost hand was looked for near where it was"


def test_scheduled_tracking_keeps_the_rendered_hand_with_fewer_model_runs(rendered, landmarker):
    frames, hand = rendered
    exhaustive = landmarker.track(frames)
    fast = landmarker.track(frames, hands_mod.TrackingSchedule())
    n_ex, n_fast = sum(bool(h) for h in exhaustive), sum(bool(h) for h in fast)
    assert n_fast >= 0.8 * n_ex > 0, (n_fast, n_ex)
    # the exhaustive way runs the palm detector on every frame
    assert landmarker.model_runs["palm"] < len(frames), landmarker.model_runs
    for i, hands in enumerate(fast):
        if hands and i in hand.index:
            t = hand.loc[i]
            t = t.iloc[0] if getattr(t, "ndim", 1) > 1 else t
            cx, cy = hands[0].landmarks[:, :2].mean(axis=0)
            pad = 0.5 * max(t["x2"] - t["x1"], t["y2"] - t["y1"])
            assert t["x1"] - pad <= cx <= t["x2"] + pad and t["y1"] - pad <= cy <= t["y2"] + pad
