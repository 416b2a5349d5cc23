"""The held-out filter of the video evaluation assets against the committed TSM's manifest."""

import pandas as pd

from h2r_pipeline import splits
from h2r_pipeline.defs.held_out import held_out_rows, write_trained_on

TSM = "data/models/tsm_quick/model.pt"


def _videos(rows):
    return pd.DataFrame(rows, columns=["partition", "video_id", "split", "seed"])


def test_the_old_demo_batch_is_refused_for_the_committed_tsm_and_the_new_one_kept():
    old_seed = 7  # what the demo's held-out batch used before: std400's seed
    new_seed = splits.video_batch("sample").seed
    raw = _videos([("sample", "a", "test", old_seed), ("sample", "b", "test", old_seed),
                   ("sample2", "c", "test", new_seed), ("std400", "d", "test", 7),
                   ("std400", "e", "train", 7), ("lab", "f", "test", None)])
    kept, overlaps = held_out_rows(raw, raw, TSM, "the TSM")
    assert kept["video_id"].tolist() == ["c", "d", "f"]
    assert overlaps == [
        "batch 'sample' is rendered with generator seed 7, like 'std400' that trained the TSM "
        "(the same scenes) (2 videos)",
        "the TSM trained on split 'train' of batch 'std400', which is evaluated (1 videos)"]


def test_a_model_trained_in_a_run_is_checked_from_its_trained_on_file(tmp_path):
    raw = _videos([("tr", "a", "train", 1), ("tr", "b", "train", 1), ("ev", "c", "test", 2),
                   ("ev2", "d", "test", 1)])
    ckpt = tmp_path / "namer.pt"
    write_trained_on(ckpt, splits.videos_trained_on(raw[raw["split"] == "train"]))
    assert splits.read_trained_on(ckpt) == {"batches": {"tr": {"seeds": [1],
                                                               "splits": ["train"]}}}
    kept, overlaps = held_out_rows(raw[raw["split"] == "test"], raw, ckpt, "the namer")
    assert kept["video_id"].tolist() == ["c"]
    assert overlaps == ["batch 'ev2' is rendered with generator seed 1, like 'tr' that trained "
                        "the namer (the same scenes) (1 videos)"]


def test_the_pretrained_namer_head_names_the_scenes_it_was_fitted_on():
    """The default namer's committed head was fitted on a batch rendered with seed 11: a batch
    rendered again with that seed is not held out from it, the demo's batches are."""
    from h2r_pipeline.video_understanding.objects.pretrained_namer import DEFAULT_HEAD

    assert splits.read_trained_on(DEFAULT_HEAD)["batches"]["namer_crops"]["seeds"] == [
        splits.video_batch("namer_crops").seed]
    raw = _videos([("lab", "a", "test", 11), ("sample", "b", "test",
                                              splits.video_batch("sample").seed)])
    kept, overlaps = held_out_rows(raw, raw, DEFAULT_HEAD, "the object namer")
    assert kept["video_id"].tolist() == ["b"]
    assert overlaps == ["batch 'lab' is rendered with generator seed 11, like 'namer_crops' "
                        "that trained the object namer (the same scenes) (1 videos)"]
