"""Regression tests of the third reliability and security pass (issue 29), one per probe.

The query sandbox (``EXPLAIN ANALYZE`` of a write, several statements), readers beside writers
and the query timeout, spreadsheet-safe CSV. The README's "Reliability" table lists each.
"""

from __future__ import annotations

import threading

import duckdb
import pandas as pd
import pytest

from h2r_pipeline import cli
from h2r_pipeline.storage import catalog as catalog_module
from h2r_pipeline.storage.catalog import Catalog, LineageRecord
from h2r_pipeline.storage.io_manager import partition_file, write_table


def _warehouse(root, rows=("a", "b")):
    """A catalog with one stored ``commands`` partition (``b``) and its lineage row."""
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    path = partition_file(cat.warehouse, "commands", "b")
    digest = write_table(pd.DataFrame({"video_id": list(rows), "command": "pick can up"}), path, "b")
    cat.record([_lineage("r1", path, digest)], refresh=["commands"])
    return cat, path


def _lineage(run_id, path, digest="x"):
    return LineageRecord(run_id=run_id, asset="commands", partition="b", kind="table",
                         code_version="v", output_path=str(path), sha256=digest, row_count=2,
                         started_at=1.0, finished_at=2.0)


def _query(root, sql, capsys, *extra):
    code = cli.main(["--data-root", str(root), "query", sql, "--format", "csv", *extra])
    out = capsys.readouterr()
    return code, out.out, out.err


def _snapshot(root):
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


# --- 1. the query sandbox -------------------------------------------------------------------

@pytest.mark.parametrize("sql", [
    # the tester's probe: EXPLAIN ANALYZE runs the COPY it explains
    "EXPLAIN ANALYZE COPY (SELECT 'x' AS video_id) TO '{table}' (FORMAT parquet, "
    "USE_TMP_FILE false)",
    "explain analyse COPY (SELECT 'x' AS video_id) TO '{table}' (FORMAT parquet)",
    "EXPLAIN COPY (SELECT 'x' AS video_id) TO '{table}' (FORMAT parquet)",
    "EXPLAIN ANALYZE CREATE TABLE t AS SELECT 1",
    "EXPLAIN (FORMAT json) COPY (SELECT 'x' AS video_id) TO '{table}' (FORMAT parquet)",
])
def test_explain_analyze_of_a_write_is_refused_and_the_table_kept(tmp_path, capsys, sql):
    _, table = _warehouse(tmp_path)
    before = _snapshot(tmp_path)
    code, out, err = _query(tmp_path, sql.format(table=table), capsys)
    assert code == 1 and "refused" in err, (out, err)
    assert _snapshot(tmp_path) == before
    code, out, _ = _query(tmp_path, "SELECT video_id FROM commands ORDER BY 1", capsys)
    assert code == 0 and out.split() == ["video_id", "a", "b"]


def test_explain_analyze_of_a_select_runs(tmp_path, capsys):
    _warehouse(tmp_path)
    code, out, err = _query(tmp_path, "EXPLAIN ANALYZE SELECT count(*) FROM commands", capsys)
    assert code == 0, err
    assert "analyzed_plan" in out


@pytest.mark.parametrize("sql", [
    "COPY (SELECT 'x' AS video_id) TO '{table}' (FORMAT parquet, USE_TMP_FILE false)",
    "EXPLAIN ANALYZE COPY (SELECT 'x' AS video_id) TO '{table}' (FORMAT parquet, "
    "USE_TMP_FILE false)",
    "COPY commands TO '{root}/out.csv'",
    "ATTACH '{root}/h2r.duckdb' AS db2",
    "SELECT * FROM read_parquet('{table}')",
    "SELECT * FROM read_csv('/etc/passwd')",
    "SET temp_directory = '{root}'",
])
def test_the_sandbox_itself_can_neither_write_nor_read_a_file(tmp_path, sql):
    """Past the statement check too: the connection has no file-system access at all."""
    cat, table = _warehouse(tmp_path)
    before = _snapshot(tmp_path)
    with cat.reader() as con, pytest.raises(duckdb.Error, match="disabled|locked"):
        con.execute(sql.format(table=table, root=tmp_path)).fetchall()
    assert _snapshot(tmp_path) == before
    assert sorted(cat.query("SELECT video_id FROM commands")["video_id"]) == ["a", "b"]


def test_what_a_query_creates_lives_in_memory_only(tmp_path):
    cat, _ = _warehouse(tmp_path)
    before = _snapshot(tmp_path)
    with cat.reader() as con:  # a table made inside the sandbox is the connection's alone
        con.execute("CREATE TABLE scratch AS SELECT 1 AS x")
        assert con.execute("SELECT x FROM scratch").fetchall() == [(1,)]
    assert _snapshot(tmp_path) == before
    with pytest.raises(duckdb.Error, match="scratch"):
        cat.query("SELECT * FROM scratch")


def test_several_statements_print_each_result(tmp_path, capsys):
    _warehouse(tmp_path)
    code, out, err = _query(tmp_path, "SELECT 1 AS one; SELECT count(*) AS n FROM commands",
                            capsys)
    assert code == 0, err
    assert out.splitlines() == ["-- [1/2] SELECT 1 AS one", "one", "1", "",
                                "-- [2/2] SELECT count(*) AS n FROM commands", "n", "2"]


def test_a_statement_after_a_read_is_checked_before_anything_runs(tmp_path, capsys):
    _, table = _warehouse(tmp_path)
    before = _snapshot(tmp_path)
    code, out, err = _query(tmp_path, f"SELECT 1; EXPLAIN ANALYZE COPY (SELECT 1) TO '{table}'",
                            capsys)
    assert code == 1 and "refused" in err and out == ""
    assert _snapshot(tmp_path) == before


def test_catalog_query_refuses_several_statements_instead_of_dropping_results(tmp_path):
    cat, _ = _warehouse(tmp_path)
    with pytest.raises(catalog_module.ReadOnlyQueryError, match="2 statements"):
        cat.query("SELECT 1; SELECT 2")
    assert [df.iloc[0, 0] for _, df in cat.query_all("SELECT 1; SELECT 2")] == [1, 2]


def test_csv_output_prefixes_cells_that_a_spreadsheet_would_run(tmp_path, capsys):
    _warehouse(tmp_path)
    sql = ("SELECT '=HYPERLINK(\"http://x\",\"y\")' AS a, '+1' AS b, '-rf' AS c, '@SUM(A1)' AS d, "
           "'plain' AS e, -3 AS f, 2.5 AS g")
    code, out, err = _query(tmp_path, sql, capsys)
    assert code == 0, err
    header, row = out.splitlines()
    assert header == "a,b,c,d,e,f,g"
    assert row == "\"'=HYPERLINK(\"\"http://x\"\",\"\"y\"\")\",'+1,'-rf,'@SUM(A1),plain,-3,2.5"


# --- 4. readers never block writers; the query timeout ---------------------------------------

def test_a_writer_proceeds_while_a_read_is_open(tmp_path):
    cat, path = _warehouse(tmp_path)
    writer = Catalog(cat.db_path, cat.warehouse, lock_timeout_s=10.0)
    with cat.reader() as con:
        result = con.execute("SELECT run_id FROM lineage")
        # the read is open (its snapshot taken); a writer takes the lock and commits meanwhile
        writer.record([_lineage("r2", path)], refresh=["commands"])
        assert result.fetchall() == [("r1",)]  # the reader sees its snapshot
    assert sorted(cat.query("SELECT run_id FROM lineage")["run_id"]) == ["r1", "r2"]


def test_a_writer_proceeds_while_catalog_query_runs(tmp_path, monkeypatch):
    """Ordering, not timing: the query is held inside its execution until the write is done;
    a query that kept the catalog's lock would make the writer time out."""
    cat, path = _warehouse(tmp_path)
    started, written = threading.Event(), threading.Event()
    real_run = catalog_module._run_with_timeout

    def held_run(con, sql, left_s, timeout_s):
        started.set()
        assert written.wait(60), "the writer never finished"
        return real_run(con, sql, left_s, timeout_s)

    monkeypatch.setattr(catalog_module, "_run_with_timeout", held_run)
    got = {}
    reader = threading.Thread(target=lambda: got.setdefault(
        "df", cat.query("SELECT run_id FROM lineage")))
    reader.start()
    try:
        assert started.wait(60)
        writer = Catalog(cat.db_path, cat.warehouse, lock_timeout_s=10.0)
        writer.record([_lineage("r2", path)], refresh=["commands"])
    finally:
        written.set()
        reader.join(60)
    assert got["df"]["run_id"].tolist() == ["r1"]


def test_a_query_past_its_timeout_is_interrupted(tmp_path, capsys):
    _warehouse(tmp_path)
    endless = "SELECT sum(hash(a.range * b.range)) FROM range(10000000) a, range(10000000) b"
    code, _, err = _query(tmp_path, endless, capsys, "--timeout", "0.5")
    assert code == 1 and "timeout of 0.5 s" in err


def test_h2r_query_has_a_default_timeout():
    args = cli.build_parser().parse_args(["query", "SELECT 1"])
    assert args.timeout == cli.DEFAULT_QUERY_TIMEOUT_S == catalog_module.DEFAULT_QUERY_TIMEOUT_S
    assert 0 < args.timeout < float("inf")
