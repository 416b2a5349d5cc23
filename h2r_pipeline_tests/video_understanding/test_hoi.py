import numpy as np
import pandas as pd
import pytest
import torch
from ioum_scene import pick_and_place_clip

from h2r_pipeline.video_understanding.hoi import (
    ClassicalHOIDetector,
    Detection,
    FrameDetections,
    TorchvisionHOIConfig,
    TorchvisionHOIDetector,
    average_precision,
    box_iou,
    crop,
    detection_targets,
    detections_from_records,
    roi_features,
    train_hoi_detector,
)


@pytest.fixture(scope="module")
def clip():
    return pick_and_place_clip(n=12, seed=0)


def _truth(rows):
    return pd.DataFrame(rows, columns=["frame_index", "kind", "x1", "y1", "x2", "y2"])


def test_box_iou_of_corner_boxes():
    assert box_iou((0, 0, 10, 10), (0, 0, 10, 10)) == pytest.approx(1.0)
    assert box_iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert box_iou((0, 0, 10, 10), (20, 20, 30, 30)) == 0.0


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


def test_roi_features_have_fixed_size_for_any_box():
    fmap = torch.arange(2 * 16 * 16, dtype=torch.float32).reshape(2, 16, 16)
    boxes = torch.tensor([[0.0, 0.0, 64.0, 64.0], [8.0, 8.0, 24.0, 40.0], [30.0, 2.0, 33.0, 5.0]])
    for mode in ("align", "pool"):
        out = roi_features(fmap, boxes, output_size=5, spatial_scale=0.25, mode=mode)
        assert out.shape == (3, 2, 5, 5)
    const = roi_features(torch.full((1, 3, 8, 8), 2.5), [[1.0, 1.0, 6.0, 6.0]], output_size=3)
    assert torch.allclose(const, torch.full((1, 3, 3, 3), 2.5))


def test_torchvision_detector_trains_saves_loads_and_detects(tmp_path, clip):
    frames, idx, truth = clip
    frames, idx = frames[:4], idx[:4]
    targets = [detection_targets(truth, i) for i in idx]
    assert sorted(targets[0]["labels"].tolist()) == [1, 2, 2, 2]
    losses = []
    cfg = TorchvisionHOIConfig(min_size=96, max_size=128, batch_size=2,
                               hand_threshold=0.0, object_threshold=0.0)
    torch.set_num_threads(1)
    det = train_hoi_detector(frames, targets, steps=2, out_path=tmp_path / "hoi.pt", seed=0,
                             config=cfg, progress=lambda s, loss: losses.append(loss))
    assert len(losses) == 2 and all(np.isfinite(losses))
    loaded = TorchvisionHOIDetector.load(tmp_path / "hoi.pt")
    out = loaded.detect(frames[:2], idx[:2])
    assert [d.frame_index for d in out] == idx[:2]
    assert all(len(d.contact) == len(d.objects) for d in out)
    feats = loaded.region_features(frames[0], [[10, 10, 60, 60], [0, 0, 20, 20]])
    assert feats.shape[0] == 2 and feats.shape[2:] == (7, 7)
    sd = det.model.state_dict()
    key = next(iter(sd))
    assert torch.equal(sd[key], loaded.model.state_dict()[key])


def test_torchvision_detector_load_names_bad_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        TorchvisionHOIDetector.load(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"weights": 1}, bad)
    with pytest.raises(ValueError, match="bad.pt"):
        TorchvisionHOIDetector.load(bad)
