import subprocess
import sys
import textwrap
import time

import pandas as pd

from h2r_pipeline.storage.catalog import Catalog, LineageRecord
from h2r_pipeline.storage.io_manager import partition_file, write_table


def _catalog(tmp_path):
    return Catalog(tmp_path / "h2r.duckdb", tmp_path / "warehouse")


def test_view_spans_all_partitions_with_partition_column(tmp_path):
    cat = _catalog(tmp_path)
    for batch, n in [("b1", 2), ("b2", 3)]:
        write_table(pd.DataFrame({"x": range(n)}), partition_file(cat.warehouse, "things", batch), batch)
    cat.refresh_view("things")
    df = cat.query("SELECT partition, count(*) AS n FROM things GROUP BY 1 ORDER BY 1")
    assert df.to_dict("list") == {"partition": ["b1", "b2"], "n": [2, 3]}


def test_lineage_rows_are_recorded(tmp_path):
    cat = _catalog(tmp_path)
    rec = LineageRecord(
        run_id="r1", asset="things", partition="b1", kind="table", code_version="v1",
        output_path="/x.parquet", sha256="ab", row_count=3, started_at=1.0, finished_at=2.0,
        inputs=[{"asset": "up", "partition": "b1", "sha256": "cd"}],
    )
    cat.record([rec])
    df = cat.query("SELECT run_id, asset, row_count, inputs FROM lineage")
    assert df.iloc[0]["run_id"] == "r1" and df.iloc[0]["row_count"] == 3
    assert '"up"' in df.iloc[0]["inputs"]


#: lineage writes per process; both start writing at once (a barrier), so they contend for the
#: lock from the first write on however fast each process starts
WRITES = 15


def test_two_processes_writing_concurrently_both_succeed(tmp_path):
    code = textwrap.dedent(
        """
        import sys, time
        from pathlib import Path
        from h2r_pipeline.storage.catalog import Catalog, LineageRecord
        root, name, n = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
        cat = Catalog(root / "h2r.duckdb", root / "warehouse")
        (root / f"ready-{name}").touch()
        while not (root / "go").exists():  # the barrier: start together
            time.sleep(0.01)
        for i in range(n):
            cat.record([LineageRecord(run_id=name, asset="a", partition=str(i),
                        kind="table", code_version=None, output_path="p", sha256="s",
                        row_count=i, started_at=0.0, finished_at=1.0)])
        """
    )
    names = ("runA", "runB")
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(tmp_path), name, str(WRITES)],
                         stderr=subprocess.PIPE)
        for name in names
    ]
    deadline = time.monotonic() + 120
    while not all((tmp_path / f"ready-{n}").exists() for n in names):
        assert time.monotonic() < deadline, "the writers never got ready"
        assert all(p.poll() is None for p in procs), procs[0].stderr.read().decode()
        time.sleep(0.05)
    (tmp_path / "go").touch()
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err.decode()
    df = _catalog(tmp_path).query("SELECT run_id, count(*) AS n FROM lineage GROUP BY 1 ORDER BY 1")
    assert df.to_dict("list") == {"run_id": ["runA", "runB"], "n": [WRITES, WRITES]}
