"""The reuse decision (storage.reuse) and the lineage journal it relies on (storage.catalog)."""

from pathlib import Path

import pandas as pd

from h2r_pipeline.storage.catalog import Catalog, LineageRecord
from h2r_pipeline.storage.io_manager import partition_file, write_table
from h2r_pipeline.storage.reuse import (
    file_sha256,
    folder_fingerprint,
    force_recompute,
    latest_stored,
    miss_reason,
    write_latest,
)


def _stored(tmp_path: Path, **over) -> tuple[Catalog, LineageRecord]:
    cat = Catalog(tmp_path / "h2r.duckdb", tmp_path / "warehouse")
    path = partition_file(cat.warehouse, "things", "b1")
    digest = write_table(pd.DataFrame({"x": [1, 2]}), path, "b1")
    rec = LineageRecord(run_id="r1", asset="things", partition="b1", kind="table",
                        code_version="v1", output_path=str(path), sha256=digest, row_count=2,
                        started_at=1.0, finished_at=2.0,
                        inputs=[{"asset": "up", "partition": "b1", "sha256": "aa"}],
                        config={"k": 1})
    for k, v in over.items():
        setattr(rec, k, v)
    return cat, rec


def test_deferred_lineage_rows_reach_the_table_at_the_next_connection(tmp_path):
    cat, rec = _stored(tmp_path)
    cat.record([rec], defer=True)
    assert not cat.db_path.exists() and cat.pending.is_file()
    with open(cat.pending, "a") as fh:
        fh.write('{"run_id": "cut sho')  # a writer killed mid-line
    df = cat.query("SELECT run_id, asset, inputs FROM lineage")
    assert df["run_id"].tolist() == ["r1"] and '"up"' in df["inputs"].iloc[0]
    assert cat.pending.exists() and not cat.db_path.exists()  # a query writes nothing
    with cat.connect():  # the next writer moves them into the table
        pass
    assert not cat.pending.exists()
    assert cat.query("SELECT run_id FROM lineage")["run_id"].tolist() == ["r1"]


def test_latest_stored_reads_the_copy_beside_the_table_or_else_the_lineage_table(tmp_path):
    cat, rec = _stored(tmp_path)
    art = LineageRecord(**{**rec.__dict__, "kind": "artifact", "output_path": "/a.png",
                           "sha256": "ff"})
    write_latest(cat.warehouse, "things", "b1", [rec, art])
    stored = latest_stored(cat, "things", "b1")
    assert stored.run_id == "r1" and stored.artifacts == [{"path": "/a.png", "sha256": "ff"}]
    assert not cat.db_path.exists()  # no DuckDB connection was needed
    (cat.warehouse / "things" / ".b1.lineage.json").unlink()
    assert latest_stored(cat, "things", "b1") is None
    cat.record([rec, art])
    stored = latest_stored(cat, "things", "b1")
    assert stored.sha256 == rec.sha256 and stored.config == {"k": 1}
    assert stored.artifacts == [{"path": "/a.png", "sha256": "ff"}]


def test_miss_reason_names_what_changed(tmp_path):
    cat, rec = _stored(tmp_path)
    cat.record([rec])
    stored = latest_stored(cat, "things", "b1")
    same = dict(code_version="v1", config={"k": 1}, inputs=list(rec.inputs))
    assert miss_reason(stored, **same) is None
    assert "code version" in miss_reason(stored, **{**same, "code_version": "v2"})
    assert "config" in miss_reason(stored, **{**same, "config": {"k": 2}})
    changed = [{"asset": "up", "partition": "b1", "sha256": "bb"}]
    assert miss_reason(stored, **{**same, "inputs": changed}) == "inputs changed: up[b1]"
    Path(rec.output_path).write_bytes(b"not the table")
    assert "changed on disk" in miss_reason(stored, **same)
    assert miss_reason(None, **same) == "no stored output"


def test_missing_or_changed_artifacts_are_misses(tmp_path):
    cat, rec = _stored(tmp_path)
    video = tmp_path / "rollout.mp4"
    video.write_bytes(b"v1")
    art = LineageRecord(**{**rec.__dict__, "kind": "artifact", "output_path": str(video),
                           "sha256": file_sha256(video)})
    cat.record([rec, art])
    same = dict(code_version="v1", config={"k": 1}, inputs=list(rec.inputs))
    assert miss_reason(latest_stored(cat, "things", "b1"), **same) is None
    video.write_bytes(b"v2")
    assert "artifact changed" in miss_reason(latest_stored(cat, "things", "b1"), **same)
    video.unlink()
    assert "artifact is missing" in miss_reason(latest_stored(cat, "things", "b1"), **same)


def test_folder_fingerprint_sees_added_and_rewritten_files(tmp_path):
    (tmp_path / "a.mp4").write_bytes(b"12345")
    first = folder_fingerprint(tmp_path)
    assert folder_fingerprint(tmp_path) == first
    (tmp_path / "b.mp4").write_bytes(b"1")
    second = folder_fingerprint(tmp_path)
    assert second != first
    (tmp_path / "b.mp4").write_bytes(b"22")
    assert folder_fingerprint(tmp_path) != second


def test_force_recompute_values():
    assert force_recompute("keyframes", "1") and force_recompute("keyframes", "all")
    assert force_recompute("keyframes", "raw_videos, keyframes")
    assert not force_recompute("keyframes", "raw_videos") and not force_recompute("keyframes", "")
