"""Tests of TSM loading, prediction and Table 3 evaluation (tsm_inference.py)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from h2r_pipeline.video_understanding.actions.clip_dataset import ClipDataset
from h2r_pipeline.video_understanding.actions.clip_records import ClipRecord
from h2r_pipeline.video_understanding.actions.tsm_inference import (
    accuracy_table,
    action_label_rows,
    clip_input,
    confusion_matrix,
    export_compact,
    label_clips,
    load_tsm,
    predict,
    topk_accuracy,
)
from h2r_pipeline.video_understanding.actions.tsm_training import train_tsm
from h2r_pipeline.vocabulary import ACTION_NAMES
from h2r_pipeline_tests.video_understanding.moving_square_clips import (
    direction_records,
    moving_square_frames,
    smoke,
)


def test_loaded_and_compact_models_predict_the_same_probabilities(tmp_path):
    recs = direction_records(tmp_path / "clips", 4)
    config = smoke(epochs=1)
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


@pytest.mark.parametrize("modality", ["rgb", "gray_diff", "rgb_diff"])
def test_clip_input_from_memory_matches_the_test_view_from_files(tmp_path, modality):
    frames = moving_square_frames(1, n_frames=12)
    folder = tmp_path / "png"
    folder.mkdir()
    paths = []
    for i, f in enumerate(frames):  # lossless, so files and memory hold the same pixels
        paths.append(str(folder / f"{i:06d}.png"))
        cv2.imwrite(paths[-1], f)
    config = smoke(modality=modality)
    from_files = ClipDataset([ClipRecord("v", paths, 0, "test")], config.n_segments, config.size,
                             train=False, modality=modality)[0][0]
    rgb = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in frames]
    assert torch.equal(clip_input(rgb, config), from_files)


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


def test_label_clips_gives_one_row_per_video_with_every_class_probability(tmp_path):
    recs = direction_records(tmp_path / "clips", 2)
    result = train_tsm(recs, [], smoke(epochs=1), tmp_path / "run")
    index = pd.DataFrame([{"video_id": r.video_id, "frame_index": i, "path": p}
                          for r in recs for i, p in enumerate(r.frame_paths)])
    df = label_clips(result.last_checkpoint, index)
    assert df["video_id"].tolist() == sorted(r.video_id for r in recs)
    probs = df[[f"p_{n}" for n in ACTION_NAMES]].to_numpy()
    assert np.allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    assert df["action"].tolist() == [ACTION_NAMES[i] for i in probs.argmax(axis=1)]
    assert "true_action" not in df and "split" not in df  # the ground truth is not read here


def test_accuracy_table_scores_each_test_set_and_draws_its_confusion_matrix(tmp_path):
    def row(true: str, predicted: str, split: str) -> dict:
        probs = {f"p_{n}": 0.0 for n in ACTION_NAMES}
        probs[f"p_{predicted}"] = 1.0
        return {"true_action": true, "split": split, **probs}

    labelled = pd.DataFrame([row("pick", "pick", "test"), row("pick", "reach", "test"),
                             row("push_left", "push_left", "novel")])
    df, pngs = accuracy_table(labelled, "resnet18", tmp_path)
    assert df["test_set"].tolist() == ["test set 1", "test set 2"]
    assert df["top1"].tolist() == [50.0, 100.0] and df["clips"].tolist() == [2, 1]
    assert df["backbone"].tolist() == ["resnet18"] * 2
    assert [p.name for p in pngs] == ["confusion_test_set_1.png", "confusion_test_set_2.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    standard, pngs = accuracy_table(labelled[labelled["split"] == "test"], "resnet18", tmp_path)
    assert standard["test_set"].tolist() == ["test set 1"] and len(pngs) == 1
