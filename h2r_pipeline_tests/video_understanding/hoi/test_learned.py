import numpy as np
import pytest
import torch

from h2r_pipeline.video_understanding.hoi.learned import (
    TorchvisionHOIConfig,
    TorchvisionHOIDetector,
    detection_targets,
    roi_features,
    train_hoi_detector,
)
from h2r_pipeline_tests.video_understanding.ioum_scene import pick_and_place_clip


@pytest.fixture(scope="module")
def clip():
    return pick_and_place_clip(n=12, seed=0)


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
