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


# --- 2. links, FIFOs and folders in a batch folder; a batch folder linked outside -------------

def _video(path, n_frames=24, seed=0):
    from h2r_pipeline_tests.conftest import write_moving_square_video

    return write_moving_square_video(path, n_frames=n_frames, seed=seed)


def _odd_batch(folder):
    """One good video beside a dangling link, a looping link, a FIFO and a folder named like
    a video (each named in annotations.csv or not)."""
    import os

    folder.mkdir(parents=True)
    _video(folder / "good.mp4")
    (folder / "dangling.mp4").symlink_to(folder / "gone.mp4")
    (folder / "loop.mp4").symlink_to(folder / "loop.mp4")
    os.mkfifo(folder / "pipe.mp4")
    (folder / "folder.mp4").mkdir()
    (folder / "notes").mkdir()  # a plain sub-folder stays ignored
    (folder / "annotations.csv").write_text("file,command\ndangling.mp4,reach can\n")
    return folder


def test_odd_entries_become_rejection_rows_and_the_rest_of_the_batch_is_accepted(tmp_path):
    from h2r_pipeline.ingest import REJECTION_REASONS, scan_batch

    batch = _odd_batch(tmp_path / "b")
    accepted, rejected, _ = scan_batch(batch)
    assert accepted["video_id"].tolist() == ["good"]
    got = dict(zip(rejected["file"], rejected["reason"], strict=True))
    assert got == {"dangling.mp4": "broken_link", "loop.mp4": "broken_link",
                   "pipe.mp4": "not_a_regular_file", "folder.mp4": "not_a_regular_file"}
    assert set(got.values()) <= set(REJECTION_REASONS)
    detail = dict(zip(rejected["file"], rejected["detail"], strict=True))
    assert "does not exist" in detail["dangling.mp4"] and "line 2" in detail["dangling.mp4"]
    assert "loops" in detail["loop.mp4"] and "FIFO" in detail["pipe.mp4"]
    assert "a folder" in detail["folder.mp4"]


def test_the_raw_fingerprint_survives_odd_entries_and_follows_a_link_target(tmp_path):
    from h2r_pipeline.storage.reuse import folder_fingerprint

    batch = _odd_batch(tmp_path / "b")
    first = folder_fingerprint(batch)  # raised FileNotFoundError / ELOOP; a FIFO never opened
    assert folder_fingerprint(batch) == first
    _video(batch / "gone.mp4")  # the dangling link's target appears
    assert folder_fingerprint(batch) != first


def _materialise_ingest(root, batch, instance=None):
    import dagster as dg

    from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
    from h2r_pipeline.defs.ingest import ingest_batch
    from h2r_pipeline.storage.io_manager import ParquetIOManager

    instance = instance or dg.DagsterInstance.ephemeral()
    if not instance.has_dynamic_partition(video_batches.name, batch):
        instance.add_dynamic_partitions(video_batches.name, [batch])
    return dg.materialize(
        [ingest_batch], partition_key=batch, instance=instance, raise_on_error=False,
        resources={"io_manager": ParquetIOManager(root=str(root)),
                   "paths": H2RPaths(root=str(root)), "profile": H2RProfile(name="smoke")})


def _table(root, asset, batch):
    return pd.read_parquet(partition_file(root / "warehouse", asset, batch))


def test_a_batch_with_odd_entries_runs_and_stores_their_rejections(tmp_path):
    root = tmp_path / "data"
    _odd_batch(root / "raw" / "odd")
    result = _materialise_ingest(root, "odd")
    assert result.success
    assert _table(root, "raw_videos", "odd")["video_id"].tolist() == ["good"]
    assert sorted(_table(root, "rejected_videos", "odd")["reason"]) == [
        "broken_link", "broken_link", "not_a_regular_file", "not_a_regular_file"]


def test_a_batch_folder_linked_outside_the_data_root_is_refused(tmp_path, capsys):
    from h2r_pipeline.defs.common import H2RPaths
    from h2r_pipeline.defs.sensors import discover_batches

    root = tmp_path / "data"
    (root / "raw").mkdir(parents=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _video(elsewhere / "a.mp4")
    (elsewhere / "READY").touch()
    (root / "raw" / "linked").symlink_to(elsewhere, target_is_directory=True)
    inside = root / "staging" / "b"  # a link that stays inside the data root is fine
    inside.mkdir(parents=True)
    _video(inside / "a.mp4")
    (inside / "READY").touch()
    (root / "raw" / "inside").symlink_to(inside, target_is_directory=True)

    ready, waiting = discover_batches(H2RPaths(root=str(root)))
    assert ready == ["inside"]
    assert "outside the data root" in waiting["linked"]
    result = _materialise_ingest(root, "linked")
    assert not result.success
    failure = next(e for e in result.all_events if e.is_step_failure)
    assert "outside the data root" in failure.event_specific_data.error.message
    assert not (root / "warehouse" / "raw_videos").exists()
    assert _materialise_ingest(root, "inside").success
    code = cli.main(["--data-root", str(root), "batch", "add", "linked"])
    assert code == 2 and "outside the data root" in capsys.readouterr().err


def _sensor_tick(instance, root, cursor):
    import dagster as dg

    from h2r_pipeline.definitions import defs
    from h2r_pipeline.defs.common import H2RPaths

    sensor = defs.resolve_sensor_def("new_video_batch_sensor")
    ctx = dg.build_sensor_context(instance=instance, cursor=cursor,
                                  resources={"paths": H2RPaths(root=str(root))})
    result = sensor(ctx)
    for req in getattr(result, "dynamic_partitions_requests", None) or []:
        instance.add_dynamic_partitions("video_batches", list(req.partition_keys))
    return result, ctx.cursor


def test_the_sensor_requests_a_batch_once_and_again_only_when_its_folder_changed(tmp_path):
    import dagster as dg

    root = tmp_path / "data"
    batch = root / "raw" / "phone"
    batch.mkdir(parents=True)
    _video(batch / "a.mp4")
    (batch / "READY").touch()
    instance = dg.DagsterInstance.ephemeral()
    first, cursor = _sensor_tick(instance, root, None)
    assert [r.partition_key for r in first.run_requests] == ["phone"]
    # the run fails (or succeeds): an unchanged folder is not requested again, tick after tick
    for _ in range(2):
        again, cursor = _sensor_tick(instance, root, cursor)
        assert isinstance(again, dg.SkipReason), again
    # the copy completes after the sensor took the folder: it is run again, under a new key
    _video(batch / "b.mp4", seed=1)
    changed, cursor = _sensor_tick(instance, root, cursor)
    assert [r.partition_key for r in changed.run_requests] == ["phone"]
    assert changed.run_requests[0].run_key != first.run_requests[0].run_key
    assert isinstance(_sensor_tick(instance, root, cursor)[0], dg.SkipReason)


def test_the_sensor_does_not_run_a_batch_that_was_added_by_hand(tmp_path):
    import dagster as dg

    root = tmp_path / "data"
    batch = root / "raw" / "manual"
    batch.mkdir(parents=True)
    _video(batch / "a.mp4")
    (batch / "READY").touch()
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions("video_batches", ["manual"])  # h2r batch add
    result, cursor = _sensor_tick(instance, root, None)
    assert isinstance(result, dg.SkipReason) and "manual" in cursor


# --- 3. a raw video replaced in place with the same size and mtime -----------------------------

def _same_size_pair(tmp_path):
    """Two real mp4s of different frame counts, the shorter padded with a ``free`` box to the
    other's size (``free`` boxes are ignored by players)."""
    import struct

    short = _video(tmp_path / "short.mp4", n_frames=24).read_bytes()
    long = _video(tmp_path / "long.mp4", n_frames=36, seed=1).read_bytes()
    assert len(long) > len(short) + 8
    pad = len(long) - len(short)
    short += struct.pack(">I4s", pad, b"free") + b"\0" * (pad - 8)
    assert len(short) == len(long)
    return short, long


def _replace_in_place_keeping_mtime(path, data):
    import os

    st = os.stat(path)
    with open(path, "r+b") as fh:  # rsync --inplace -t: same inode, same size
        fh.write(data)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # cp -p / rsync -t keep the mtime
    after = os.stat(path)
    assert (after.st_size, after.st_mtime_ns) == (st.st_size, st.st_mtime_ns)


def test_the_raw_fingerprint_sees_a_same_size_same_mtime_replacement(tmp_path):
    from h2r_pipeline.storage.reuse import folder_fingerprint

    (tmp_path / "a.mp4").write_bytes(b"x" * 4096)
    first = folder_fingerprint(tmp_path)
    middle = b"x" * 2000 + b"y" + b"x" * 2095  # one byte in the middle differs
    _replace_in_place_keeping_mtime(tmp_path / "a.mp4", middle)
    assert folder_fingerprint(tmp_path) != first


def test_a_raw_video_replaced_in_place_is_scanned_again(tmp_path):
    root = tmp_path / "data"
    batch = root / "raw" / "swap"
    batch.mkdir(parents=True)
    short, long = _same_size_pair(tmp_path)
    (batch / "v.mp4").write_bytes(short)
    import dagster as dg

    instance = dg.DagsterInstance.ephemeral()
    assert _materialise_ingest(root, "swap", instance).success
    assert _table(root, "raw_videos", "swap")["frame_count"].tolist() == [24]
    _replace_in_place_keeping_mtime(batch / "v.mp4", long)
    result = _materialise_ingest(root, "swap", instance)
    assert result.success
    assert result.asset_materializations_for_node("ingest_batch")[0].metadata[
        "reused"].value is False
    table = _table(root, "raw_videos", "swap")
    assert table["frame_count"].tolist() == [36]
    import hashlib

    assert table["sha256"].tolist() == [hashlib.sha256(long).hexdigest()]


# --- 5. labels as people write them -------------------------------------------------------------

def test_labels_outside_the_grammar_keep_their_videos_as_free_text(tmp_path):
    from h2r_pipeline.ground_truth import with_ground_truth

    root = tmp_path / "data"
    batch = root / "raw" / "people"
    batch.mkdir(parents=True)
    for i, name in enumerate(("a", "b", "c")):
        _video(batch / f"{name}.mp4", seed=i)
    (batch / "annotations.csv").write_text(
        "file,command\na.mp4,move wooden block\nb.mp4,put marker next to watch\n"
        "c.mp4,put marker into black bowl\n")
    import dagster as dg

    instance = dg.DagsterInstance.ephemeral()
    result = _materialise_ingest(root, "people", instance)
    assert result.success
    # every video goes on to inference, none is rejected for its label
    assert _table(root, "raw_videos", "people")["video_id"].tolist() == ["a", "b", "c"]
    assert _table(root, "rejected_videos", "people").empty
    labels = _table(root, "annotations", "people").set_index("video_id")
    assert labels["command"].tolist() == ["move wooden block", "put marker next to watch",
                                          "put marker into black bowl"]
    # parsed as far as the grammar allows; warned where it does not
    assert labels.loc["a", "action"] == "move" and labels.loc["b", "action"] == ""
    assert labels.loc["c", ["action", "object", "target"]].tolist() == [
        "put_into", "marker", "black bowl"]
    assert "bad_command" in labels.loc["a", "label_note"]
    assert "bad_command" in labels.loc["b", "label_note"]
    assert labels.loc["c", "label_note"] == ""
    logged = [e.user_message for e in instance.all_logs(result.run_id)]
    assert sum("label kept as far as it could be used, video accepted" in m for m in logged) == 2
    # the free text is ground truth for BLEU
    preds = pd.DataFrame({"partition": "people", "video_id": ["a", "b"], "command": "x"})
    scored = with_ground_truth(preds, labels.reset_index(), "command")
    assert scored["gt_command"].tolist() == ["move wooden block", "put marker next to watch"]


# --- 6. smaller ones -------------------------------------------------------------------------

def test_a_png_renamed_to_mp4_is_not_a_video(tmp_path):
    import cv2
    import numpy as np

    from h2r_pipeline.video_understanding.video.video_io import VideoError, probe_video

    image = np.full((48, 64, 3), 90, np.uint8)
    for ext in ("png", "jpg"):
        assert cv2.imwrite(str(tmp_path / f"still.{ext}"), image)
        (tmp_path / f"still.{ext}").rename(tmp_path / f"still_{ext}.mp4")
        with pytest.raises(VideoError) as err:
            probe_video(tmp_path / f"still_{ext}.mp4")
        assert err.value.reason == "not_a_video", err.value
        assert "image" in err.value.detail


def _zero_track_timescale(data):
    import struct

    data = bytearray(data)
    i = data.find(b"mdhd")
    version = data[i + 4]
    at = i + 4 + 4 + (8 if version == 0 else 16)
    assert struct.unpack(">I", data[at:at + 4])[0] > 0
    data[at:at + 4] = b"\0\0\0\0"
    return bytes(data)


def test_an_mp4_with_a_zero_time_scale_is_bad_fps(tmp_path):
    from h2r_pipeline.video_understanding.video.video_io import VideoError, probe_video

    path = _video(tmp_path / "z.mp4")
    path.write_bytes(_zero_track_timescale(path.read_bytes()))
    with pytest.raises(VideoError) as err:
        probe_video(path)
    assert err.value.reason == "bad_fps", err.value
    assert "time scale of 0" in err.value.detail


def test_a_file_named_like_an_option_gets_no_id_that_starts_with_a_dash(tmp_path):
    from h2r_pipeline.ingest import scan_batch
    from h2r_pipeline.storage.names import UnsafeNameError, check_video_id

    _video(tmp_path / "-rf.mp4")
    _video(tmp_path / "ok.mp4")
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted["video_id"].tolist() == ["ok"]
    assert rejected["reason"].tolist() == ["bad_filename"]
    assert "starts with '-'" in rejected["detail"][0]
    with pytest.raises(UnsafeNameError):
        check_video_id("-rf")
    # an annotation row cannot give such an id either
    (tmp_path / "-rf.mp4").rename(tmp_path / "rf.mp4")
    (tmp_path / "annotations.csv").write_text("file,video_id\nrf.mp4,--help\n")
    accepted, rejected, _ = scan_batch(tmp_path)
    assert accepted["video_id"].tolist() == ["ok"]
    assert rejected["reason"].tolist() == ["bad_annotation"]


@pytest.fixture(scope="module")
def env():
    from h2r_pipeline.robot_imitation.env import UR5eSuctionEnv

    e = UR5eSuctionEnv(task="pick", n_objects=2, max_steps=2)
    yield e
    e.close()


@pytest.mark.parametrize("bad", [float("inf"), float("-inf"), float("nan")])
def test_the_env_refuses_inf_and_nan_actions_alike(env, bad):
    import numpy as np

    env.reset(seed=0)
    action = np.zeros(7, dtype=np.float32)
    action[2] = bad
    with pytest.raises(ValueError, match=r"non-finite values \(inf or NaN\)"):
        env.step(action)


def test_stepping_after_the_episode_ended_raises_until_reset(env):
    import numpy as np

    env.reset(seed=0)
    for _ in range(2):
        _, _, term, trunc, info = env.step(np.zeros(7, dtype=np.float32))
    assert term or trunc
    with pytest.raises(RuntimeError, match=r"after the episode ended \(timeout\).*reset"):
        env.step(np.zeros(7, dtype=np.float32))
    env.reset(seed=1)
    env.step(np.zeros(7, dtype=np.float32))  # a new episode steps again


def test_reset_after_close_says_the_env_is_closed():
    from h2r_pipeline.robot_imitation.env import UR5eSuctionEnv

    e = UR5eSuctionEnv(task="reach", n_objects=2)
    e.close()
    with pytest.raises(RuntimeError, match="closed"):
        e.reset(seed=0)
