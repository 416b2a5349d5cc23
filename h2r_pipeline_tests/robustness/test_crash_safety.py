"""SIGKILL in the middle of a write leaves nothing half-written, and a re-run finishes the job.

The video test kills the per-batch materialisation right before the second clip folder of
``downsampled_clips`` is renamed into place (that folder complete in its hidden temporary, the
first one published), then checks the warehouse, the artifact folders and DuckDB, and that a
re-run gives the same tables and artifacts as an uninterrupted run on a copy of the batch. The
training test kills TSM training right before the rename that would publish the second epoch's
``last.pt``. Each process kills itself at that rename (``kill_before_replace.py``), so the kill
point is exact, not a race against a poll.
"""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path

import torch
from robustness_checks import (
    artifact_contents,
    assert_artifact_folders_complete,
    assert_duckdb_opens,
    assert_no_visible_temporaries,
    assert_parquet_readable,
    finish,
    normalised_table,
    start_batch_run,
    start_script,
    visible,
    wait_killed,
    write_batch,
)

from h2r_pipeline.settings import DataPaths

BATCH = "crash"


def test_sigkill_during_video_processing_leaves_no_partial_output_and_rerun_matches(tmp_path):
    killed_root, clean_root = tmp_path / "killed", tmp_path / "clean"
    videos = write_batch(killed_root / "raw" / BATCH, n_videos=10, n_frames=48, size=(240, 180))
    shutil.copytree(killed_root / "raw", clean_root / "raw")
    clips_dir = DataPaths(killed_root).artifact_dir("downsampled_clips", BATCH)

    # killed right before the second clip folder is renamed into place
    wait_killed(start_batch_run(killed_root, BATCH, kill_before=(f"{clips_dir}/[!.]*", 2)))
    assert assert_artifact_folders_complete(clips_dir) == 1
    assert [p for p in clips_dir.iterdir() if p.is_dir() and not visible(p)], \
        "the second clip folder was not being written when the run was killed"
    assert_artifact_folders_complete(DataPaths(killed_root).artifact_dir("keyframes", BATCH))
    assert_parquet_readable(killed_root)
    assert_no_visible_temporaries(killed_root)
    assert_duckdb_opens(killed_root)

    # the re-run of the killed batch and an uninterrupted run of its copy, side by side
    rerun, reference = start_batch_run(killed_root, BATCH), start_batch_run(clean_root, BATCH)
    finish(rerun), finish(reference)
    tables = assert_parquet_readable(killed_root)
    assert set(tables) == set(assert_parquet_readable(clean_root))
    for asset, files in tables.items():
        assert [f.name for f in files] == [f"{BATCH}.parquet"], files
        got = normalised_table(files[0], killed_root)
        want = normalised_table(clean_root / "warehouse" / asset / f"{BATCH}.parquet", clean_root)
        assert got.equals(want), f"{asset}: re-run after SIGKILL differs from a clean run"
    for asset in ("downsampled_clips", "keyframes"):
        folder = DataPaths(killed_root).artifact_dir(asset, BATCH)
        assert assert_artifact_folders_complete(folder) == len(videos)
        assert artifact_contents(folder, killed_root) == artifact_contents(
            DataPaths(clean_root).artifact_dir(asset, BATCH), clean_root)
    assert_no_visible_temporaries(killed_root)
    cat = assert_duckdb_opens(killed_root)
    assert cat.query("SELECT count(*) AS n FROM raw_videos")["n"].tolist() == [len(videos)]


TRAIN = textwrap.dedent(
    """
    import sys
    from tsm_records import smoke_config, tiny_records
    from h2r_pipeline.video_understanding.actions.tsm_training import train_tsm
    train_tsm(tiny_records(sys.argv[1]), [], smoke_config(int(sys.argv[3])), sys.argv[2])
    """
)


def _trained_weights(checkpoint: Path) -> dict[str, torch.Tensor]:
    from h2r_pipeline.video_understanding.actions.tsm_inference import load_tsm

    model, meta = load_tsm(checkpoint, device="cpu")
    return {"epoch": meta["epoch"], **model.state_dict()}


def test_sigkill_while_a_tsm_checkpoint_is_written_keeps_the_last_complete_one(tmp_path):
    from tsm_records import smoke_config, tiny_records

    from h2r_pipeline.video_understanding.actions.tsm_inference import load_tsm
    from h2r_pipeline.video_understanding.actions.tsm_training import train_tsm

    epochs, frames, run = 3, tmp_path / "frames", tmp_path / "run"
    records = tiny_records(frames)

    # killed right before the rename that publishes epoch 2's last.pt: its temporary is
    # written, the visible last.pt is still epoch 1's
    script = tmp_path / "train.py"
    script.write_text(TRAIN)
    wait_killed(start_script([str(script), str(frames), str(run), str(epochs)],
                             Path(__file__).parent, kill_before=(str(run / "last.pt"), 2)))
    assert [p for p in run.iterdir() if not visible(p) and p.stat().st_size > 0], \
        "no checkpoint was being written when training was killed"
    names = {p.name for p in run.iterdir() if visible(p)}
    assert "last.pt" in names and names <= {"last.pt", "best.pt"}, names
    for name in names:  # every visible checkpoint is a complete one of epoch 1
        _, meta = load_tsm(run / name, device="cpu")
        assert meta["epoch"] == 1

    threads = torch.get_num_threads()
    try:
        resumed = train_tsm(records, [], smoke_config(epochs), run)
        clean = train_tsm(records, [], smoke_config(epochs), tmp_path / "clean")
    finally:
        torch.set_num_threads(threads)
    assert resumed.resumed_from_epoch >= 1 and resumed.epochs_completed == epochs
    got, want = _trained_weights(resumed.last_checkpoint), _trained_weights(clean.last_checkpoint)
    assert got.pop("epoch") == want.pop("epoch") == epochs
    for key, value in want.items():
        torch.testing.assert_close(got[key], value, rtol=1e-4, atol=1e-5, msg=key)
    assert {p.name for p in run.iterdir() if visible(p)} == {"last.pt", "best.pt"}
