"""The registry of splits and seed ranges: disjoint, and overlaps found and named."""

from __future__ import annotations

import dataclasses

import pytest

from h2r_pipeline import splits


def test_registered_ranges_and_batch_seeds_are_disjoint_and_a_clash_is_refused(monkeypatch):
    splits.assert_disjoint()
    clash = dataclasses.replace(splits.RL_EVALUATION, start=10_400, stop=10_600)
    monkeypatch.setattr(splits, "RL_RANGES", (*splits.RL_RANGES[:4], clash))
    with pytest.raises(AssertionError, match="demonstrations .* evaluation .* overlap"):
        splits.assert_disjoint()
    monkeypatch.undo()
    twin = splits.VideoBatch("demo_again", 7, "standard", "a re-render of std400")
    monkeypatch.setattr(splits, "VIDEO_BATCHES", (*splits.VIDEO_BATCHES, twin))
    with pytest.raises(AssertionError, match="std400 and demo_again share generator seed 7"):
        splits.assert_disjoint()


def test_policy_training_seeds_follow_the_training_formulas_and_miss_the_evaluation():
    cfg = {"n_envs": 2, "demo_episodes": 500, "dagger_rounds": 3, "dagger_episodes": 50}
    got = splits.policy_trained_on(cfg, seed=4)
    assert got == {"training_envs": [4, 6], "demonstrations": [10_004, 10_504],
                   "dagger": [20_004, 20_154]}
    ev = (splits.RL_EVALUATION.start, splits.RL_EVALUATION.start + 100)
    assert splits.seed_overlaps(ev, got) == []
    # the old evaluation seed (10_000) was the first demonstration scenes
    assert splits.seed_overlaps((10_000, 10_100), splits.policy_trained_on(cfg, 0)) == [
        "evaluation seeds 10000..10099 were demonstrations seeds of training ([10000, 10500))"]
    with pytest.raises(ValueError, match="leave the demonstrations range"):
        splits.policy_trained_on({"demo_episodes": 20_000}, 0)


def test_video_overlap_names_a_trained_split_and_a_re_rendered_seed():
    trained = splits.video_trained_on({"std400": [7], "std1200": [21]})
    evaluated = [("std400", "test", 7), ("std400", "train", 7), ("sample", "test", 7),
                 ("sample", "test", 7), ("fresh", "test", 31), ("real", "test", None)]
    got = splits.video_overlaps(evaluated, trained, "the TSM")
    assert got == [
        "the TSM trained on split 'train' of batch 'std400', which is evaluated (1 videos)",
        "batch 'sample' is rendered with generator seed 7, like 'std400' that trained the TSM "
        "(the same scenes) (2 videos)"]


def test_read_trained_on_reads_the_committed_tsm_manifest_and_refuses_a_silent_one(tmp_path):
    rec = splits.read_trained_on("data/models/tsm_quick/model.pt")
    assert rec["batches"]["std400"] == {"seeds": [7], "splits": ["train"]}
    (tmp_path / "model.pt").write_bytes(b"")
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(ValueError, match="no trained_on record"):
        splits.read_trained_on(tmp_path / "model.pt")
