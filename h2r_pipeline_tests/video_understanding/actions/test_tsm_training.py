"""Tests of TSM training and resume (tsm_training.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from h2r_pipeline.video_understanding.actions.clip_dataset import FrameCache
from h2r_pipeline.video_understanding.actions.tsm_config import TrainConfig
from h2r_pipeline.video_understanding.actions.tsm_inference import load_tsm, predict
from h2r_pipeline.video_understanding.actions.tsm_training import (
    _frame_cache,
    make_optimiser,
    train_tsm,
)
from h2r_pipeline.vocabulary import ACTION_NAMES
from h2r_pipeline_tests.video_understanding.moving_square_clips import (
    direction_records,
    smoke,
)


def test_training_checkpoints_each_epoch_reports_progress_and_resumes(tmp_path):
    recs = direction_records(tmp_path / "clips", 6)
    seen = []
    out = tmp_path / "run"
    first = train_tsm(recs[:4], recs[4:], smoke(epochs=1), out, progress=seen.append)
    assert (out / "last.pt").exists() and (out / "best.pt").exists()
    assert [s["epoch"] for s in seen] == [1]
    assert set(seen[0]) >= {"epoch", "train_loss", "train_acc", "val_top1", "seconds"}
    assert first.steps == 1 and first.resumed_from_epoch == 0
    # a new call with more epochs continues after the saved epoch
    second = train_tsm(recs[:4], recs[4:], smoke(epochs=3), out, progress=seen.append)
    assert second.resumed_from_epoch == 1
    assert [s["epoch"] for s in seen] == [1, 2, 3]
    assert [h["epoch"] for h in second.history] == [1, 2, 3]
    assert second.steps == 3 and torch.load(out / "last.pt", weights_only=True)["epoch"] == 3
    # a finished run is not trained again
    third = train_tsm(recs[:4], recs[4:], smoke(epochs=3), out)
    assert third.resumed_from_epoch == 3 and third.steps == 3
    with pytest.raises(ValueError, match="cannot resume.*backbone"):
        train_tsm(recs[:4], [], smoke(epochs=4, backbone="resnet34"), out)


def test_training_is_reproducible_with_a_seed(tmp_path):
    recs = direction_records(tmp_path / "clips", 4)
    a = train_tsm(recs, [], smoke(epochs=1, seed=3), tmp_path / "a")
    b = train_tsm(recs, [], smoke(epochs=1, seed=3), tmp_path / "b")
    assert a.history[0]["train_loss"] == pytest.approx(b.history[0]["train_loss"], rel=1e-5)
    wa = torch.load(a.last_checkpoint, weights_only=True)["model"]["fc.weight"]
    wb = torch.load(b.last_checkpoint, weights_only=True)["model"]["fc.weight"]
    assert torch.allclose(wa, wb, atol=1e-6)


def test_adamw_and_bf16_options_train_a_loadable_model(tmp_path):
    with pytest.raises(ValueError, match="optimizer"):
        TrainConfig(optimizer="lbfgs")
    model = torch.nn.Linear(3, 2)
    assert isinstance(make_optimiser(model, smoke(optimizer="adamw")), torch.optim.AdamW)
    sgd = make_optimiser(model, smoke())
    assert isinstance(sgd, torch.optim.SGD) and sgd.param_groups[0]["momentum"] == 0.9
    recs = direction_records(tmp_path / "clips", 2)
    config = smoke(epochs=1, batch_size=2, optimizer="adamw", base_lr=0.01, bf16=True, zero_init_residual=True)
    result = train_tsm(recs, recs, config, tmp_path / "run")
    assert np.isfinite(result.history[0]["train_loss"])
    model, meta = load_tsm(result.last_checkpoint, device="cpu")
    assert meta["config"].optimizer == "adamw" and meta["config"].bf16
    assert np.allclose(predict(model, recs, meta["config"]).sum(axis=1), 1.0, atol=1e-3)


def test_coarse_epochs_train_on_fewer_smaller_frames_and_validate_at_full_shape(tmp_path):
    recs = direction_records(tmp_path / "clips", 4, n_frames=12)
    config = smoke(epochs=3, coarse_epochs=2, coarse_shape=(2, 16))
    assert [config.epoch_shape(e) for e in range(3)] == [(2, 16), (2, 16), (4, 32)]
    result = train_tsm(recs, recs[:2], config, tmp_path / "run")
    assert [h["shape"] for h in result.history] == [[2, 16], [2, 16], [4, 32]]
    assert all(np.isfinite(h["val_top1"]) for h in result.history)
    model, meta = load_tsm(result.last_checkpoint, device="cpu")
    assert model.n_segments == 4 and meta["config"].coarse_shape == (2, 16)
    assert predict(model, recs, meta["config"]).shape == (4, len(ACTION_NAMES))
    with pytest.raises(ValueError, match="coarse_epochs"):
        TrainConfig(epochs=3, coarse_epochs=3)


def test_training_rejects_unlabelled_records(tmp_path):
    recs = direction_records(tmp_path / "clips", 2)
    with pytest.raises(ValueError, match="need labels"):
        train_tsm([replace(recs[0], label=None)], [], smoke(), tmp_path / "run")


def test_tsm_learns_motion_direction_from_identical_frame_sets(tmp_path):
    # the two classes show the same frames in opposite order: only temporal modelling can tell
    recs = direction_records(tmp_path / "clips", 8)
    config = smoke(epochs=10, batch_size=4, base_lr=0.1, min_crop_area=1.0, max_aspect_jitter=1.0,
                    colour_jitter=0.0, warmup_epochs=0.0, dropout=0.0)
    # validated on clips it never trained on (other seeds: other squares and paths)
    held_out = direction_records(tmp_path / "held", 8, split="test", first=100)
    result = train_tsm(recs, held_out, config, tmp_path / "run")
    assert result.history[-1]["val_top1"] == 1.0


def test_gray_diff_tsm_learns_motion_direction(tmp_path):
    recs = direction_records(tmp_path / "clips", 8)
    config = smoke(epochs=10, batch_size=4, base_lr=0.1, min_crop_area=1.0, max_aspect_jitter=1.0,
                    colour_jitter=0.0, warmup_epochs=0.0, dropout=0.0, modality="gray_diff")
    # validated on clips it never trained on (other seeds: other squares and paths)
    held_out = direction_records(tmp_path / "held", 8, split="test", first=100)
    result = train_tsm(recs, held_out, config, tmp_path / "run")
    assert result.history[-1]["val_top1"] == 1.0
    _, meta = load_tsm(result.last_checkpoint)
    assert meta["config"].modality == "gray_diff"  # prediction rebuilds the same input


def test_training_caches_frames_only_in_its_own_process():
    assert isinstance(_frame_cache(smoke()), FrameCache)
    assert _frame_cache(smoke(frame_cache_mb=0)) is None
    assert _frame_cache(smoke(num_workers=2)) is None  # a worker's cache dies with its epoch


def test_the_command_line_trains_on_several_batches_and_measures_each(tmp_path, capsys):
    """``python -m ...tsm_training --batch A B --export``: one model from both train splits,
    each batch's test split measured, what trained it in the manifest for the held-out check."""
    import json

    from h2r_pipeline.splits import read_trained_on
    from h2r_pipeline.synthetic import SynthConfig, generate_batch
    from h2r_pipeline.video_understanding.actions.tsm_training import main

    batches = []
    for name, seed in (("first", 201), ("second", 202)):
        generate_batch(tmp_path / name, SynthConfig(
            n_videos=4, seed=seed, size=(96, 72), fps=6, duration_s=1.0,
            actions=("pick", "move"), test_fraction=0.5))
        batches.append(str(tmp_path / name))
    out = tmp_path / "model" / "model.pt"
    main(["--batch", *batches, "--frames", str(tmp_path / "frames"), "--out",
          str(tmp_path / "run"), "--profile", "smoke", "--val-fraction", "0", "--export", str(out)])
    printed = capsys.readouterr().out
    assert "synthetic standard test (first)" in printed and "(second)" in printed
    manifest = json.loads(out.with_name("manifest.json").read_text())
    assert set(manifest["datasets"]) == {"first", "second"}
    assert {"synthetic standard test (first)", "synthetic standard test (second)"} <= set(
        manifest["evaluation"])
    assert read_trained_on(out) == {"batches": {
        "first": {"seeds": [201], "splits": ["train"]},
        "second": {"seeds": [202], "splits": ["train"]}}}
    model, meta = load_tsm(out, device="cpu")
    assert meta["config"].n_segments == 4 and manifest["sha256"] and manifest["file"] == "model.pt"


def test_the_command_line_refuses_two_batches_of_one_name_before_extracting_frames(tmp_path):
    from h2r_pipeline.video_understanding.actions.tsm_training import main

    with pytest.raises(SystemExit, match="share a name"):
        main(["--batch", str(tmp_path / "a" / "std400"), str(tmp_path / "b" / "std400"),
              "--frames", str(tmp_path / "frames"), "--out", str(tmp_path / "run")])
    assert not (tmp_path / "frames").exists()
