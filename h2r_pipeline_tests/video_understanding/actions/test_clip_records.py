"""Tests of the AUM clip records (clip_records.py): index, batch folders, hold-out split."""

from __future__ import annotations

from pathlib import Path

import cv2
import pandas as pd
import pytest

from h2r_pipeline.video_understanding.actions.clip_records import (
    ClipRecord,
    extract_clip_frames,
    holdout_split,
    records_from_batch,
    records_from_index,
)
from h2r_pipeline.vocabulary import ACTION_NAMES
from h2r_pipeline_tests.video_understanding.moving_square_clips import (
    PUSH_LEFT,
    PUSH_RIGHT,
    moving_square_frames,
)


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
    frames = moving_square_frames(1, n_frames=48, size=(64, 48))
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
        for f in moving_square_frames(direction, n_frames=16):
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
