"""Tests of the AUM data, training and evaluation code (action_understanding.py)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from h2r_pipeline.video_understanding.action_understanding import (
    SSV2_TEMPLATE_MAP,
    ClipDataset,
    ClipRecord,
    FrameCache,
    TrainConfig,
    _frame_cache,
    action_label_rows,
    centre_region,
    clip_input,
    confusion_matrix,
    export_compact,
    extract_clip_frames,
    gray_diff_frames,
    gray_diff_from_luma,
    holdout_split,
    load_ssv2,
    load_tsm,
    make_optimiser,
    plot_confusion_matrix,
    plot_training_curve,
    predict,
    records_from_batch,
    records_from_index,
    sample_indices,
    ssv2_template_key,
    topk_accuracy,
    train_tsm,
)
from h2r_pipeline.vocabulary import ACTION_NAMES

PUSH_LEFT, PUSH_RIGHT = ACTION_NAMES.index("push_left"), ACTION_NAMES.index("push_right")


def _moving_square_frames(direction: int, n_frames: int = 8, size=(48, 36), seed: int = 0):
    """BGR frames of a white square sliding right (+1) or left (-1) over a dark background."""
    rng = np.random.default_rng(seed)
    w, h = size
    y = int(rng.integers(4, h - 14))
    frames = []
    for i in range(n_frames):
        img = np.full((h, w, 3), 30, np.uint8)
        frac = i / (n_frames - 1)
        x = int(4 + (w - 18) * (frac if direction > 0 else 1 - frac))
        img[y:y + 10, x:x + 10] = 230
        frames.append(img)
    return frames


def _write_clip(folder: Path, frames) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, f in enumerate(frames):
        p = folder / f"{i:06d}.jpg"
        cv2.imwrite(str(p), f)
        paths.append(str(p))
    return paths


def _direction_records(root: Path, n: int, split: str = "train", n_frames: int = 8,
                       first: int = 0):
    """``n`` clips of a square moving right or left; clip i is drawn with seed i (so clips
    from ``first`` >= another set's ``n`` are new scenes, held out from it)."""
    records = []
    for i in range(first, first + n):
        direction = 1 if i % 2 else -1
        paths = _write_clip(root / f"{split}{i}", _moving_square_frames(direction, n_frames, seed=i))
        records.append(ClipRecord(f"{split}{i}", paths, PUSH_RIGHT if direction > 0 else PUSH_LEFT,
                                  split))
    return records


def _write_webm(path: Path, frames, fps: float = 12.0) -> None:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"VP80"), fps, (w, h))
    for f in frames:
        writer.write(f)
    writer.release()


# ---------------------------------------------------------------------------- sampling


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


# ---------------------------------------------------------------------------- records


def test_records_from_index_orders_frames_and_maps_labels():
    frames = pd.DataFrame({
        "video_id": ["a", "a", "a", "b", "b"],
        "frame_index": [6, 0, 3, 0, 3],
        "timestamp": [0.75, 0.0, 0.375, 0.0, 0.375],
        "path": ["a6.jpg", "a0.jpg", "a3.jpg", "b0.jpg", "b3.jpg"],
    })
    ann = pd.DataFrame({"video_id": ["a", "b"], "action": ["put_into", None],
                        "split": ["train", "test"]})
    recs = records_from_index(frames, ann)
    assert recs[0] == ClipRecord("a", ["a0.jpg", "a3.jpg", "a6.jpg"],
                                 ACTION_NAMES.index("put_into"), "train")
    assert recs[1].label is None and recs[1].split == "test"
    assert [r.split for r in records_from_index(frames, None)] == ["unlabelled", "unlabelled"]


def test_records_from_index_rejects_unknown_actions_and_missing_clips():
    frames = pd.DataFrame({"video_id": ["a"], "frame_index": [0], "timestamp": [0.0],
                           "path": ["a0.jpg"]})
    with pytest.raises(ValueError, match="video a.*unknown action 'juggle'"):
        records_from_index(frames, pd.DataFrame({"video_id": ["a"], "action": ["juggle"],
                                                 "split": ["train"]}))
    ann = pd.DataFrame({"video_id": ["a", "zz"], "action": ["pick", "pick"],
                        "split": ["train", "train"]})
    with pytest.raises(ValueError, match="zz"):
        records_from_index(frames, ann)
    assert [r.video_id for r in records_from_index(frames, ann, missing="skip")] == ["a"]


def test_extract_clip_frames_reduces_a_video_to_8_fps_jpegs(tmp_path):
    video = tmp_path / "demo.mp4"
    frames = _moving_square_frames(1, n_frames=48, size=(64, 48))
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, (64, 48))
    for f in frames:
        writer.write(f)
    writer.release()
    paths = extract_clip_frames(video, tmp_path / "frames", target_fps=8, max_side=32)
    assert 14 <= len(paths) <= 16  # 2 s at 8 fps (near-duplicates may drop one)
    img = cv2.imread(paths[0])
    assert img.shape == (24, 32, 3)
    assert paths == sorted(paths)
    with pytest.raises(ValueError, match="nothing.mp4"):
        extract_clip_frames(tmp_path / "nothing.mp4", tmp_path / "x")


def test_records_from_batch_extracts_frames_once_and_keeps_labels(tmp_path):
    batch = tmp_path / "batch"
    batch.mkdir()
    for name, direction in (("v0", 1), ("v1", -1)):
        writer = cv2.VideoWriter(str(batch / f"{name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                 16.0, (48, 36))
        for f in _moving_square_frames(direction, n_frames=16):
            writer.write(f)
        writer.release()
    pd.DataFrame({"video_id": ["v0", "v1"], "file": ["v0.mp4", "v1.mp4"],
                  "action": ["push_right", "push_left"], "split": ["train", "test"]}
                 ).to_csv(batch / "annotations.csv", index=False)
    recs = records_from_batch(batch, tmp_path / "frames")
    assert [(r.video_id, r.label, r.split) for r in recs] == [("v0", PUSH_RIGHT, "train"),
                                                              ("v1", PUSH_LEFT, "test")]
    assert 7 <= len(recs[0].frame_paths) <= 8  # 1 s at 8 fps
    first = Path(recs[0].frame_paths[0]).stat().st_mtime_ns
    again = records_from_batch(batch, tmp_path / "frames")
    assert again == recs and Path(again[0].frame_paths[0]).stat().st_mtime_ns == first


# ---------------------------------------------------------------------------- dataset


def test_dataset_gives_normalised_clips_and_labels(tmp_path):
    recs = _direction_records(tmp_path, 2)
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
    paths = _write_clip(tmp_path / "half", [img] * 4)
    ds = ClipDataset([ClipRecord("half", paths, 0, "train")], n_segments=4, size=32, train=True)
    for epoch in range(25):
        ds.set_epoch(epoch)
        x = ds[0][0]
        assert float(x[..., :8].mean()) > float(x[..., -8:].mean())


def test_multi_clip_three_crop_views(tmp_path):
    recs = _direction_records(tmp_path, 1, n_frames=12)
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
    recs = _direction_records(tmp_path, 2, n_frames=12)
    still = _write_clip(tmp_path / "still", [_moving_square_frames(1, 12)[0]] * 12)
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
    recs = _direction_records(tmp_path, 2, n_frames=12)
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
    config = _smoke(epochs=1, modality="rgb_diff")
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
    recs = [ClipRecord("c", _write_clip(tmp_path / "c", [img] * 4), 0, "train")]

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
    config = _smoke(roi=0.5)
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
    recs = _direction_records(tmp_path, 3, n_frames=12)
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


def test_training_caches_frames_only_in_its_own_process():
    assert isinstance(_frame_cache(_smoke()), FrameCache)
    assert _frame_cache(_smoke(frame_cache_mb=0)) is None
    assert _frame_cache(_smoke(num_workers=2)) is None  # a worker's cache dies with its epoch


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


def test_holdout_split_is_disjoint_stable_and_sized():
    recs = [ClipRecord(f"demo_{i:04d}", ["x.jpg"], 0, "train") for i in range(2000)]
    train, val = holdout_split(recs, 0.1)
    assert len(train) + len(val) == 2000 and 150 < len(val) < 250
    assert not {r.video_id for r in train} & {r.video_id for r in val}
    # growing the batch never moves a clip between the two sides
    train2, val2 = holdout_split(recs[:1000], 0.1)
    assert {r.video_id for r in val2} == {r.video_id for r in val if int(r.video_id[5:]) < 1000}
    assert holdout_split(recs, 0.0) == (recs, [])
    with pytest.raises(ValueError, match="fraction"):
        holdout_split(recs, 1.0)


@pytest.mark.parametrize("modality", ["rgb", "gray_diff", "rgb_diff"])
def test_clip_input_from_memory_matches_the_test_view_from_files(tmp_path, modality):
    frames = _moving_square_frames(1, n_frames=12)
    folder = tmp_path / "png"
    folder.mkdir()
    paths = []
    for i, f in enumerate(frames):  # lossless, so files and memory hold the same pixels
        paths.append(str(folder / f"{i:06d}.png"))
        cv2.imwrite(paths[-1], f)
    config = _smoke(modality=modality)
    from_files = ClipDataset([ClipRecord("v", paths, 0, "test")], config.n_segments, config.size,
                             train=False, modality=modality)[0][0]
    rgb = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in frames]
    assert torch.equal(clip_input(rgb, config), from_files)


def test_a_video_file_record_is_decoded(tmp_path):
    webm = tmp_path / "clip.webm"
    _write_webm(webm, _moving_square_frames(1, n_frames=10))
    ds = ClipDataset([ClipRecord("v", [str(webm)], 0, "test")], 4, 32, train=False)
    assert ds[0][0].shape == (4, 3, 32, 32)


def test_missing_frame_file_is_named(tmp_path):
    ds = ClipDataset([ClipRecord("v", [str(tmp_path / "gone.jpg")], 0, "test")], 2, 16, train=False)
    with pytest.raises(FileNotFoundError, match="gone.jpg"):
        ds[0]


# ---------------------------------------------------------------------------- SSv2


def _write_ssv2_fixture(root: Path) -> None:
    # like the real file: every template, ours and others, by its bare name
    names = ["Holding something"] + [ssv2_template_key(t) for t in SSV2_TEMPLATE_MAP]
    labels = {name: str(i) for i, name in enumerate(names)}
    (root / "something-something-v2-labels.json").write_text(json.dumps(labels))
    train = [
        {"id": "101", "label": "picking a cup up", "template": "Picking [something] up",
         "placeholders": ["a cup"]},
        {"id": "102", "label": "pushing a pen from left to right",
         "template": "Pushing [something] from left to right", "placeholders": ["a pen"]},
        {"id": "103", "label": "holding a phone", "template": "Holding [something]",
         "placeholders": ["a phone"]},
        {"id": "104", "label": "putting a key into a box",
         "template": "Putting [something] into [something]", "placeholders": ["a key", "a box"]},
    ]
    (root / "something-something-v2-train.json").write_text(json.dumps(train))
    (root / "something-something-v2-validation.json").write_text(json.dumps(train[:1]))
    _write_clip(root / "frames" / "101", _moving_square_frames(1, 6))
    (root / "videos").mkdir()
    _write_webm(root / "videos" / "102.webm", _moving_square_frames(1, 10))
    _write_webm(root / "videos" / "103.webm", _moving_square_frames(-1, 10))
    # 104 has neither frames nor video


def test_ssv2_loader_maps_templates_and_drops_the_rest(tmp_path):
    _write_ssv2_fixture(tmp_path)
    with pytest.warns(UserWarning, match="1 mapped train clips"):
        recs = load_ssv2(tmp_path, "train")
    assert [(r.video_id, ACTION_NAMES[r.label]) for r in recs] == [("101", "pick"),
                                                                   ("102", "push_right")]
    assert len(recs[0].frame_paths) == 6 and recs[1].frame_paths[0].endswith("102.webm")
    ds = ClipDataset(recs, n_segments=4, size=32, train=True)
    assert ds[1][0].shape == (4, 3, 32, 32)
    val = load_ssv2(tmp_path, "validation")
    assert [r.split for r in val] == ["validation"]
    with pytest.raises(FileNotFoundError, match="104"):
        load_ssv2(tmp_path, "train", missing="raise")


def test_ssv2_loader_names_a_broken_file(tmp_path):
    _write_ssv2_fixture(tmp_path)
    (tmp_path / "something-something-v2-validation.json").write_text("{not json")
    with pytest.raises(ValueError, match="something-something-v2-validation.json"):
        load_ssv2(tmp_path, "validation")
    (tmp_path / "something-something-v2-validation.json").write_text(json.dumps([{"label": "x"}]))
    with pytest.raises(ValueError, match="entry 0 lacks"):
        load_ssv2(tmp_path, "validation")


def test_ssv2_map_covers_every_action_class_with_bracketed_templates():
    assert set(SSV2_TEMPLATE_MAP.values()) == set(ACTION_NAMES)
    assert all("[something]" in t or "[part]" in t for t in SSV2_TEMPLATE_MAP)
    assert ssv2_template_key("Touching (without moving) [part] of [something]") == \
        "Touching (without moving) part of something"


# ---------------------------------------------------------------------------- config


def test_profiles_follow_the_issue_and_scale_lr_with_the_batch():
    quick = TrainConfig.profile("quick")
    assert (quick.backbone, quick.size, quick.n_segments) == ("resnet18", 112, 8)
    paper = TrainConfig.profile("paper")
    assert (paper.backbone, paper.size, paper.n_segments) == ("resnet50", 224, 8)
    assert paper.lr == pytest.approx(0.01) and paper.lr_steps == (20, 40) and paper.epochs == 50
    assert (paper.weight_decay, paper.dropout, paper.clip_grad) == (1e-4, 0.5, 20.0)
    assert (paper.optimizer, paper.momentum, paper.bf16) == ("sgd", 0.9, False)
    assert replace(paper, batch_size=16).lr == pytest.approx(0.0025)
    assert TrainConfig.profile("paper", backbone="resnet101").backbone == "resnet101"
    with pytest.raises(ValueError, match="unknown profile"):
        TrainConfig.profile("huge")
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="linear")
    assert TrainConfig.from_dict(quick.to_dict()) == quick


# ---------------------------------------------------------------------------- training


def _smoke(**kw) -> TrainConfig:
    return TrainConfig.profile("smoke", **kw)


def test_training_checkpoints_each_epoch_reports_progress_and_resumes(tmp_path):
    recs = _direction_records(tmp_path / "clips", 6)
    seen = []
    out = tmp_path / "run"
    first = train_tsm(recs[:4], recs[4:], _smoke(epochs=1), out, progress=seen.append)
    assert (out / "last.pt").exists() and (out / "best.pt").exists()
    assert [s["epoch"] for s in seen] == [1]
    assert set(seen[0]) >= {"epoch", "train_loss", "train_acc", "val_top1", "seconds"}
    assert first.steps == 1 and first.resumed_from_epoch == 0
    # a new call with more epochs continues after the saved epoch
    second = train_tsm(recs[:4], recs[4:], _smoke(epochs=3), out, progress=seen.append)
    assert second.resumed_from_epoch == 1
    assert [s["epoch"] for s in seen] == [1, 2, 3]
    assert [h["epoch"] for h in second.history] == [1, 2, 3]
    assert second.steps == 3 and torch.load(out / "last.pt", weights_only=True)["epoch"] == 3
    # a finished run is not trained again
    third = train_tsm(recs[:4], recs[4:], _smoke(epochs=3), out)
    assert third.resumed_from_epoch == 3 and third.steps == 3
    with pytest.raises(ValueError, match="cannot resume.*backbone"):
        train_tsm(recs[:4], [], _smoke(epochs=4, backbone="resnet34"), out)


def test_training_is_reproducible_with_a_seed(tmp_path):
    recs = _direction_records(tmp_path / "clips", 4)
    a = train_tsm(recs, [], _smoke(epochs=1, seed=3), tmp_path / "a")
    b = train_tsm(recs, [], _smoke(epochs=1, seed=3), tmp_path / "b")
    assert a.history[0]["train_loss"] == pytest.approx(b.history[0]["train_loss"], rel=1e-5)
    wa = torch.load(a.last_checkpoint, weights_only=True)["model"]["fc.weight"]
    wb = torch.load(b.last_checkpoint, weights_only=True)["model"]["fc.weight"]
    assert torch.allclose(wa, wb, atol=1e-6)


def test_adamw_and_bf16_options_train_a_loadable_model(tmp_path):
    with pytest.raises(ValueError, match="optimizer"):
        TrainConfig(optimizer="lbfgs")
    model = torch.nn.Linear(3, 2)
    assert isinstance(make_optimiser(model, _smoke(optimizer="adamw")), torch.optim.AdamW)
    sgd = make_optimiser(model, _smoke())
    assert isinstance(sgd, torch.optim.SGD) and sgd.param_groups[0]["momentum"] == 0.9
    recs = _direction_records(tmp_path / "clips", 2)
    config = _smoke(epochs=1, batch_size=2, optimizer="adamw", base_lr=0.01, bf16=True, zero_init_residual=True)
    result = train_tsm(recs, recs, config, tmp_path / "run")
    assert np.isfinite(result.history[0]["train_loss"])
    model, meta = load_tsm(result.last_checkpoint, device="cpu")
    assert meta["config"].optimizer == "adamw" and meta["config"].bf16
    assert np.allclose(predict(model, recs, meta["config"]).sum(axis=1), 1.0, atol=1e-3)


def test_coarse_epochs_train_on_fewer_smaller_frames_and_validate_at_full_shape(tmp_path):
    recs = _direction_records(tmp_path / "clips", 4, n_frames=12)
    config = _smoke(epochs=3, coarse_epochs=2, coarse_shape=(2, 16))
    assert [config.epoch_shape(e) for e in range(3)] == [(2, 16), (2, 16), (4, 32)]
    result = train_tsm(recs, recs[:2], config, tmp_path / "run")
    assert [h["shape"] for h in result.history] == [[2, 16], [2, 16], [4, 32]]
    assert all(np.isfinite(h["val_top1"]) for h in result.history)
    model, meta = load_tsm(result.last_checkpoint, device="cpu")
    assert model.n_segments == 4 and meta["config"].coarse_shape == (2, 16)
    assert predict(model, recs, meta["config"]).shape == (4, len(ACTION_NAMES))
    with pytest.raises(ValueError, match="coarse_epochs"):
        TrainConfig(epochs=3, coarse_epochs=3)


def test_an_epochs_override_keeps_the_profiles_share_of_coarse_epochs():
    assert TrainConfig.profile("quick").coarse_epochs == 4
    assert TrainConfig.profile("quick", epochs=2).coarse_epochs == 1  # the demo's short run
    assert TrainConfig.profile("quick", epochs=1).coarse_epochs == 0
    assert TrainConfig.profile("quick", epochs=28).coarse_epochs == 8
    assert TrainConfig.profile("quick", epochs=5, coarse_epochs=0).coarse_epochs == 0
    assert TrainConfig.profile("paper", epochs=3).coarse_epochs == 0


def test_training_rejects_unlabelled_records(tmp_path):
    recs = _direction_records(tmp_path / "clips", 2)
    with pytest.raises(ValueError, match="need labels"):
        train_tsm([replace(recs[0], label=None)], [], _smoke(), tmp_path / "run")


def test_tsm_learns_motion_direction_from_identical_frame_sets(tmp_path):
    # the two classes show the same frames in opposite order: only temporal modelling can tell
    recs = _direction_records(tmp_path / "clips", 8)
    config = _smoke(epochs=10, batch_size=4, base_lr=0.1, min_crop_area=1.0, max_aspect_jitter=1.0,
                    colour_jitter=0.0, warmup_epochs=0.0, dropout=0.0)
    # validated on clips it never trained on (other seeds: other squares and paths)
    held_out = _direction_records(tmp_path / "held", 8, split="test", first=100)
    result = train_tsm(recs, held_out, config, tmp_path / "run")
    assert result.history[-1]["val_top1"] == 1.0


def test_gray_diff_tsm_learns_motion_direction(tmp_path):
    recs = _direction_records(tmp_path / "clips", 8)
    config = _smoke(epochs=10, batch_size=4, base_lr=0.1, min_crop_area=1.0, max_aspect_jitter=1.0,
                    colour_jitter=0.0, warmup_epochs=0.0, dropout=0.0, modality="gray_diff")
    # validated on clips it never trained on (other seeds: other squares and paths)
    held_out = _direction_records(tmp_path / "held", 8, split="test", first=100)
    result = train_tsm(recs, held_out, config, tmp_path / "run")
    assert result.history[-1]["val_top1"] == 1.0
    _, meta = load_tsm(result.last_checkpoint)
    assert meta["config"].modality == "gray_diff"  # prediction rebuilds the same input


def test_loaded_and_compact_models_predict_the_same_probabilities(tmp_path):
    recs = _direction_records(tmp_path / "clips", 4)
    config = _smoke(epochs=1)
    result = train_tsm(recs, [], config, tmp_path / "run")
    model, meta = load_tsm(result.last_checkpoint, device="cpu")
    assert meta["config"].backbone == "resnet18" and meta["class_names"] == list(ACTION_NAMES)
    probs = predict(model, recs, meta["config"], batch_size=3)
    assert probs.shape == (4, len(ACTION_NAMES))
    assert np.allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    compact = export_compact(result.last_checkpoint, tmp_path / "model.pt", {"note": "smoke"})
    assert compact.stat().st_size < 0.6 * result.last_checkpoint.stat().st_size
    small, small_meta = load_tsm(compact, device="cpu")
    assert small_meta["note"] == "smoke"
    assert np.allclose(predict(small, recs, small_meta["config"]), probs, atol=2e-2)
    views = predict(model, recs, replace(meta["config"], test_clips=2, three_crop=True))
    assert views.shape == probs.shape
    bad = tmp_path / "bad.pt"
    torch.save({"weights": 1}, bad)
    with pytest.raises(ValueError, match="bad.pt"):
        load_tsm(bad)


# ---------------------------------------------------------------------------- metrics


def test_topk_accuracy_and_confusion_matrix_count_exactly():
    probs = np.array([[0.7, 0.2, 0.1], [0.1, 0.3, 0.6], [0.5, 0.4, 0.1], [0.2, 0.2, 0.6]])
    labels = [0, 1, 1, 2]
    acc = topk_accuracy(probs, labels, ks=(1, 2))
    assert acc == {"top1": 0.5, "top2": 1.0}
    cm = confusion_matrix(probs, labels, 3)
    assert cm.tolist() == [[1, 0, 0], [1, 0, 1], [0, 0, 1]]
    with pytest.raises(ValueError, match="do not match"):
        topk_accuracy(probs, [0, 1])


def test_action_label_rows_give_top5_and_robot_primitive():
    probs = np.zeros((1, len(ACTION_NAMES)))
    probs[0, ACTION_NAMES.index("put_onto")] = 0.6
    probs[0, ACTION_NAMES.index("pick")] = 0.3
    probs[0, ACTION_NAMES.index("push_left")] = 0.1
    rows = action_label_rows([ClipRecord("v1", ["x.jpg"], None, "test")], probs)
    assert rows[0]["action"] == "put_onto" and rows[0]["primitive"] == "put"
    assert rows[0]["top_actions"][:3] == ["put_onto", "pick", "push_left"]
    assert len(rows[0]["top_probs"]) == 5 and rows[0]["true_action"] is None


def test_plots_are_written_as_png(tmp_path):
    cm = np.array([[3, 1], [0, 4]])
    p1 = plot_confusion_matrix(cm, ["pick", "put_into"], tmp_path / "cm.png")
    hist = [{"epoch": 1, "train_loss": 2.0, "train_acc": 0.3, "val_top1": 0.2},
            {"epoch": 2, "train_loss": 1.0, "train_acc": 0.6, "val_top1": 0.5}]
    p2 = plot_training_curve(hist, tmp_path / "curve.png")
    for p in (p1, p2):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*.png"))  # no temporary file left behind
