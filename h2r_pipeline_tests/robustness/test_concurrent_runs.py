"""Runs at the same time: two on different batches and two on the same batch.

Three processes start together (batch ``a`` twice, batch ``b`` once). None may hit a DuckDB or
file lock error, every asset keeps exactly one Parquet file per partition with the rows of one
run (nothing lost, nothing doubled), artifact folders stay complete, and the lineage table
names every run that wrote a partition.
"""

from __future__ import annotations

import re

from robustness_checks import (
    assert_artifact_folders_complete,
    assert_duckdb_opens,
    assert_no_visible_temporaries,
    assert_parquet_readable,
    finish,
    start_batch_run,
    write_batch,
)

from h2r_pipeline.settings import DataPaths

LOCK_ERRORS = ("database is locked", "Could not set lock", "Conflicting lock",
               "could not be acquired")
#: the columns that identify one row of each per-batch table
ROW_KEYS = {
    "raw_videos": ["video_id"],
    "rejected_videos": ["file", "video_id", "reason"],
    "downsampled_clips": ["video_id", "frame_index"],
    "keyframes": ["video_id", "frame_index"],
}


def test_concurrent_runs_on_the_same_and_on_different_batches_lose_and_double_nothing(tmp_path):
    root = tmp_path / "data"
    videos = {b: write_batch(root / "raw" / b, n_videos=3) for b in ("a", "b")}
    procs = {name: start_batch_run(root, batch) for name, batch in
             [("a1", "a"), ("a2", "a"), ("b", "b")]}
    run_ids = {}
    for name, proc in procs.items():
        out = finish(proc)
        assert not [e for e in LOCK_ERRORS if e in out], f"run {name} met a lock error:\n{out}"
        run_ids[name] = re.search(r"RUN_ID (\S+) SUCCESS", out).group(1)

    tables = assert_parquet_readable(root)
    assert set(ROW_KEYS) <= set(tables), sorted(tables)
    cat = assert_duckdb_opens(root)
    for asset, keys in ROW_KEYS.items():
        assert sorted(p.name for p in tables[asset]) == ["a.parquet", "b.parquet"], tables[asset]
        rows = cat.query(f"SELECT * FROM {asset}")
        dup = rows[rows.duplicated(["partition", *keys], keep=False)]
        assert dup.empty, f"{asset}: rows written twice:\n{dup}"
    per_batch = cat.query("SELECT partition, list(video_id ORDER BY video_id) AS ids "
                          "FROM raw_videos GROUP BY 1 ORDER BY 1")
    assert per_batch["partition"].tolist() == ["a", "b"]
    assert [list(ids) for ids in per_batch["ids"]] == [videos["a"], videos["b"]]
    clips = cat.query("SELECT partition, count(DISTINCT video_id) AS n FROM downsampled_clips "
                      "GROUP BY 1 ORDER BY 1")
    assert clips["n"].tolist() == [3, 3]

    for batch in ("a", "b"):
        for asset in ("downsampled_clips", "keyframes"):
            folder = DataPaths(root).artifact_dir(asset, batch)
            assert assert_artifact_folders_complete(folder) == len(videos[batch]), folder
    assert_no_visible_temporaries(root)

    lineage = cat.query("SELECT asset, partition, run_id FROM lineage WHERE kind = 'table'")
    for asset in ROW_KEYS:
        for batch, runs in [("a", {run_ids["a1"], run_ids["a2"]}), ("b", {run_ids["b"]})]:
            rows = lineage[(lineage["asset"] == asset) & (lineage["partition"] == batch)]
            assert set(rows["run_id"]) == runs, f"{asset}: lineage of batch {batch}"
