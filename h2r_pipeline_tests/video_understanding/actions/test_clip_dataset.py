"""Tests of the AUM clip dataset (clip_dataset.py): sampling, modalities, cache, views."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from h2r_pipeline.video_understanding.actions.clip_dataset import (
    ClipDataset,
    FrameCache,
    centre_region,
    gray_diff_frames,
    gray_diff_from_luma,
    sample_indices,
)
from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord
from h2r_pipeline.video_understanding.actions.tsm_config import TrainConfig
from h2r_pipeline.video_understanding.actions.tsm_inference import clip_input, load_tsm, predict
from h2r_pipeline.video_understanding.actions.tsm_training import train_tsm
from h2r_pipeline.vocabulary import ACTION_NAMES
from h2r_pipeline_tests.video_understanding.moving_square_clips import (
    PUSH_LEFT,
    direction_records,
    moving_square_frames,
    smoke,
    write_clip,
    write_webm,
)


def test_test_sampling_takes_segment_centres():
    assert sample_indices(16, 8, "test").tolist() == [1, 3, 5, 7, 9, 11, 13, 15]
    assert sample_indices(8, 8, "test").tolist() == list(range(8))


def test_train_sampling_takes_one_random_frame_inside_each_segment():
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(50):
        idx = sample_indices(40, 8, "train", rng)
        assert all(5 * s <= i < 5 * (s + 1) for s, i in enumerate(idx))
        seen.add(tuple(idx))
    assert len(seen) > 40  # offsets really are random
    a = sample_indices(40, 8, "train", np.random.default_rng(7))
    b = sample_indices(40, 8, "train", np.random.default_rng(7))
    assert np.array_equal(a, b)


def test_short_clips_repeat_frames_in_order():
    idx = sample_indices(3, 8, "test")
    assert len(idx) == 8 and set(idx.tolist()) == {0, 1, 2}
    assert np.all(np.diff(idx) >= 0)
    idx = sample_indices(1, 8, "train", np.random.default_rng(0))
    assert idx.tolist() == [0] * 8


def test_multi_clip_testing_spreads_offsets_within_segments():
    idx = sample_indices(32, 8, "test", n_clips=2)
    assert idx.shape == (2, 8)
    assert idx[0].tolist() == [1, 5, 9, 13, 17, 21, 25, 29]
    assert idx[1].tolist() == [3, 7, 11, 15, 19, 23, 27, 31]
    with pytest.raises(ValueError, match="testing only"):
        sample_indices(32, 8, "train", np.random.default_rng(0), n_clips=2)


def test_dataset_gives_normalised_clips_and_labels(tmp_path):
    recs = direction_records(tmp_path, 2)
    ds = ClipDataset(recs, n_segments=4, size=32, train=True, seed=0)
    x, y = ds[0]
    assert x.shape == (4, 3, 32, 32) and x.dtype == torch.float32
    assert y == PUSH_LEFT
    assert -2.2 < float(x.min()) and float(x.max()) < 2.7  # ImageNet-normalised range
    ds.set_epoch(0)
    assert torch.equal(ds[1][0], ds[1][0])  # augmentation is a function of (seed, epoch, item)
    ds.set_epoch(1)
    x1 = ds[1][0]
    ds.set_epoch(0)
    assert not torch.equal(ds[1][0], x1)
    test = ClipDataset(recs, n_segments=4, size=32, train=False)
    assert torch.equal(test[0][0], test[0][0])
    unlabelled = ClipDataset([replace(recs[0], label=None)], 4, 32, train=False)
    assert unlabelled[0][1] == -1


def test_training_augmentation_never_flips_left_and_right(tmp_path):
    img = np.zeros((36, 48, 3), np.uint8)
    img[:, :24] = 255  # bright left half
    paths = write_clip(tmp_path / "half", [img] * 4)
    ds = ClipDataset([ClipRecord("half", paths, 0, "train")], n_segments=4, size=32, train=True)
    for epoch in range(25):
        ds.set_epoch(epoch)
        x = ds[0][0]
        assert float(x[..., :8].mean()) > float(x[..., -8:].mean())


def test_multi_clip_three_crop_views(tmp_path):
    recs = direction_records(tmp_path, 1, n_frames=12)
    ds = ClipDataset(recs, n_segments=4, size=24, train=False, n_clips=2, three_crop=True)
    x, _ = ds[0]
    assert x.shape == (6, 4, 3, 24, 24)
    # the three crops of a 48 x 36 frame differ (left, centre, right)
    assert not torch.equal(x[0], x[2])
    with pytest.raises(ValueError, match="testing only"):
        ClipDataset(recs, 4, 24, train=True, three_crop=True)


def test_gray_diff_input_holds_luma_and_its_backward_and_forward_differences():
    triples = np.zeros((2, 3, 4, 4, 3), np.float32)
    triples[0, 0], triples[0, 1], triples[0, 2] = 100.0, 110.0, 90.0  # t-1, t, t+1 (gray)
    x = gray_diff_frames(triples)
    assert x.shape == (2, 4, 4, 3)
    assert np.allclose(x[0, ..., 0], 110.0, atol=1e-3)  # luma of t
    assert np.allclose(x[0, ..., 1], 128.0 + 2 * 10.0, atol=1e-3)  # t - (t-1)
    assert np.allclose(x[0, ..., 2], 128.0 - 2 * 20.0, atol=1e-3)  # (t+1) - t
    assert np.allclose(x[1, ..., 1:], 128.0)  # a still frame has no motion


def test_gray_diff_dataset_shows_motion_and_keeps_shapes_in_every_view(tmp_path):
    recs = direction_records(tmp_path, 2, n_frames=12)
    still = write_clip(tmp_path / "still", [moving_square_frames(1, 12)[0]] * 12)
    recs.append(ClipRecord("still", still, PUSH_LEFT, "train"))
    train = ClipDataset(recs, n_segments=4, size=32, train=True, modality="gray_diff",
                        colour_jitter=0.0, min_crop_area=1.0, max_aspect_jitter=1.0)
    x, _ = train[0]
    assert x.shape == (4, 3, 32, 32)
    def motion(clip: torch.Tensor) -> float:  # spread of the difference channels
        return max(float(clip[:, c].std()) for c in (1, 2))

    assert motion(x) > 0.1 and motion(train[2][0]) < 1e-4  # only moving clips show motion
    test = ClipDataset(recs, 4, 24, train=False, n_clips=2, three_crop=True, modality="gray_diff")
    assert test[0][0].shape == (6, 4, 3, 24, 24)
    with pytest.raises(ValueError, match="modality"):
        ClipDataset(recs, 4, 24, train=False, modality="flow")
    with pytest.raises(ValueError, match="modality"):
        TrainConfig(modality="depth")


def test_rgb_diff_input_holds_the_colour_frame_and_the_luma_differences(tmp_path):
    recs = direction_records(tmp_path, 2, n_frames=12)
    kw = dict(n_segments=4, size=32, colour_jitter=0.0, min_crop_area=1.0, max_aspect_jitter=1.0)
    both = ClipDataset(recs, train=True, modality="rgb_diff", **kw)[1][0]
    rgb = ClipDataset(recs, train=True, modality="rgb", **kw)[1][0]
    gray = ClipDataset(recs, train=True, modality="gray_diff", **kw)[1][0]
    assert both.shape == (4, 5, 32, 32)
    # the same frame t (same seed and sampling): colour as in rgb, motion as in gray_diff, each
    # normalised by its own statistics
    assert torch.allclose(both[:, :3], rgb, atol=1e-4)
    scale = torch.tensor([0.224 / 0.225, 0.225 / 0.225]).view(1, 2, 1, 1)
    shift = torch.tensor([(0.456 - 0.5) / 0.225, (0.406 - 0.5) / 0.225]).view(1, 2, 1, 1)
    assert torch.allclose(both[:, 3:], gray[:, 1:] * scale + shift, atol=0.05)  # uint8 luma
    test = ClipDataset(recs, 4, 24, train=False, n_clips=2, three_crop=True, modality="rgb_diff")
    assert test[0][0].shape == (6, 4, 5, 24, 24)
    config = smoke(epochs=1, modality="rgb_diff")
    result = train_tsm(recs, recs, config, tmp_path / "run")
    model, meta = load_tsm(result.last_checkpoint, device="cpu")
    assert model.base.conv1.in_channels == 5 and meta["config"].modality == "rgb_diff"
    assert predict(model, recs, meta["config"]).shape == (2, len(ACTION_NAMES))


def test_centre_region_keeps_the_middle_of_the_frame():
    frame = np.arange(120 * 160).reshape(120, 160)
    mid = centre_region(frame, 0.5)
    assert mid.shape == (60, 80) and mid[0, 0] == frame[30, 40] and mid[-1, -1] == frame[89, 119]
    assert centre_region(frame, 1.0) is frame


def test_roi_enlarges_the_scene_centre_in_every_view_and_is_validated(tmp_path):
    # a 48 x 36 frame: a bright 12 x 8 block at the centre on a dark ground
    img = np.full((36, 48, 3), 20, np.uint8)
    img[14:22, 18:30] = 240
    recs = [ClipRecord("c", write_clip(tmp_path / "c", [img] * 4), 0, "train")]

    def bright_share(ds: ClipDataset) -> float:
        x = ds[0][0]
        return float((x[:, 0] > 0).float().mean())

    kw = dict(n_segments=4, size=24, colour_jitter=0.0, min_crop_area=1.0, max_aspect_jitter=1.0)
    whole, zoomed = (bright_share(ClipDataset(recs, train=t, roi=r, **kw))
                     for t, r in ((False, 1.0), (False, 0.5)))
    # the block is 96 of 1728 source pixels; in the central half of the width and height (the
    # whole block is inside it) it is 96 of 432: four times the share of the network input
    assert whole == pytest.approx(96 / 1728, abs=0.015)
    assert zoomed == pytest.approx(96 / 432, abs=0.03)
    assert bright_share(ClipDataset(recs, train=True, roi=0.5, **kw)) == pytest.approx(zoomed)
    config = smoke(roi=0.5)
    decoded = [cv2.imread(path)[..., ::-1] for path in recs[0].frame_paths]  # RGB, as read
    assert torch.equal(clip_input(decoded, config),
                       ClipDataset(recs, config.n_segments, config.size, train=False, roi=0.5)[0][0])
    with pytest.raises(ValueError, match="roi"):
        TrainConfig(roi=0.0)
    with pytest.raises(ValueError, match="roi"):
        ClipDataset(recs, 4, 24, train=False, roi=1.5)


def test_gray_diff_from_luma_matches_the_rgb_path():
    rng = np.random.default_rng(0)
    triples = rng.uniform(0, 255, size=(3, 3, 5, 6, 3)).astype(np.float32)
    luma = triples @ np.array([0.299, 0.587, 0.114], np.float32)
    assert np.allclose(gray_diff_from_luma(luma), gray_diff_frames(triples), atol=1e-3)


@pytest.mark.parametrize("modality", ["rgb", "gray_diff"])
def test_frame_cache_serves_later_epochs_without_changing_a_clip(tmp_path, modality):
    recs = direction_records(tmp_path, 3, n_frames=12)
    kw = dict(n_segments=4, size=32, train=True, seed=3, modality=modality)
    plain = ClipDataset(recs, **kw)
    cache = FrameCache(64 * 2**20)
    cached = ClipDataset(recs, cache=cache, **kw)
    for epoch in range(2):
        plain.set_epoch(epoch)
        cached.set_epoch(epoch)
        for i in range(len(recs)):
            assert torch.equal(plain[i][0], cached[i][0])
    assert 0 < len(cache) <= 3 * 12  # only the sampled frames are read
    misses, hits = cache.misses, cache.hits
    for i in range(len(recs)):  # the same epoch again: every frame comes from the cache
        cached[i]
    assert cache.misses == misses and cache.hits > hits
    # gray_diff keeps one luma channel per frame, a third of the RGB bytes
    frame_bytes = 48 * 36 * (3 if modality == "rgb" else 1)
    assert cache.bytes == len(cache) * frame_bytes
    test = ClipDataset(recs, 4, 32, train=False, modality=modality, cache=FrameCache(2**20))
    assert torch.equal(test[1][0], ClipDataset(recs, 4, 32, train=False, modality=modality)[1][0])


def test_frame_cache_stops_keeping_frames_at_its_budget():
    cache = FrameCache(max_bytes=250)
    calls = []

    def loader(n):
        def load():
            calls.append(n)
            return np.zeros(n, np.uint8)
        return load

    cache.get(("rgb", "a"), loader(100))
    cache.get(("rgb", "b"), loader(100))
    cache.get(("rgb", "c"), loader(100))  # over the budget: returned but not kept
    assert len(cache) == 2 and cache.bytes == 200
    cache.get(("rgb", "a"), loader(100))
    cache.get(("rgb", "c"), loader(100))
    assert calls == [100, 100, 100, 100]  # "a" came from the cache, "c" was decoded again
    assert (cache.hits, cache.misses) == (1, 4)


def test_a_video_file_record_is_decoded(tmp_path):
    webm = tmp_path / "clip.webm"
    write_webm(webm, moving_square_frames(1, n_frames=10))
    ds = ClipDataset([ClipRecord("v", [str(webm)], 0, "test")], 4, 32, train=False)
    assert ds[0][0].shape == (4, 3, 32, 32)


def test_missing_frame_file_is_named(tmp_path):
    ds = ClipDataset([ClipRecord("v", [str(tmp_path / "gone.jpg")], 0, "test")], 2, 16, train=False)
    with pytest.raises(FileNotFoundError, match="gone.jpg"):
        ds[0]
