"""Regression tests of the reliability and security probes of issue 19, one test per case.

Each test names the probe it keeps: hostile partition names, replaced videos behind a cache,
hostile SQL through ``h2r query``, kills during training and after a rename, variable-frame-rate
videos, and leftovers of killed writers. The README's "Reliability" section lists them.
"""

from __future__ import annotations

from pathlib import Path

import dagster as dg
import numpy as np
import pandas as pd
import pytest
from conftest import write_moving_square_video

from h2r_pipeline import cli
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.defs.sensors import discover_batches
from h2r_pipeline.settings import DataPaths
from h2r_pipeline.storage.io_manager import ParquetIOManager, partition_file
from h2r_pipeline.storage.names import (
    UnsafeNameError,
    check_asset_name,
    check_batch_name,
    check_partition_key,
    check_video_id,
)

#: refused as any kind of name
HOSTILE_NAMES = ["../../escape", "..", "a/b", "bad name!", "ünï", "", "ok\n", "a\0b", "/abs",
                 "x" * 129]
#: refused as batch names and partition keys (a folder name a shell would take for an option,
#: too long, or with a dot)
HOSTILE_BATCH_NAMES = ["-lead", "x" * 65, "a.b", "a|b|"]


def _files_under(folder):
    return sorted(p for p in folder.rglob("*") if p.is_file()) if folder.exists() else []


# --- 1. names that become paths -------------------------------------------------------------

@pytest.mark.parametrize("name", HOSTILE_NAMES)
def test_hostile_names_are_refused_with_the_rule(name):
    for check in (check_batch_name, check_partition_key, check_video_id, check_asset_name):
        with pytest.raises(UnsafeNameError, match="refused"):
            check(name)
    paths = DataPaths.default()
    for build in (paths.batch_dir, lambda n: paths.artifact_dir("keyframes", n),
                  lambda n: paths.artifact_dir(n), lambda n: paths.video_dir("keyframes", "b", n),
                  lambda n: partition_file(paths.warehouse, "keyframes", n),
                  lambda n: partition_file(paths.warehouse, n, "b")):
        with pytest.raises(UnsafeNameError):
            build(name)


@pytest.mark.parametrize("name", HOSTILE_BATCH_NAMES)
def test_hostile_batch_names_are_refused(name):
    with pytest.raises(UnsafeNameError, match="batch name"):
        check_batch_name(name)
    with pytest.raises(UnsafeNameError, match="partition key"):
        check_partition_key(name)
    with pytest.raises(UnsafeNameError):
        DataPaths.default().batch_dir(name)


def test_good_names_pass():
    assert check_batch_name("std400_novel") == "std400_novel"
    assert check_partition_key("pick|sac") == "pick|sac"  # a multi-partition key
    assert check_video_id("clip.v2_01") == "clip.v2_01"
    assert check_asset_name("hand_object_crops") == "hand_object_crops"


def test_sensor_skips_folders_with_unsafe_names(tmp_path):
    raw = tmp_path / "raw"
    for name in ("good-1", "bad name!", "ünï", "-lead"):
        (raw / name).mkdir(parents=True)
        (raw / name / "annotations.csv").write_text("video_id,file\n")
        (raw / name / "READY").write_text("")  # complete folders: only the name can refuse them
    ready, skipped = discover_batches(H2RPaths(root=str(tmp_path)))
    assert ready == ["good-1"]
    assert sorted(skipped) == sorted(["bad name!", "ünï", "-lead"])
    assert all(why.startswith("not a batch name") for why in skipped.values())


def _materialise_batch_assets(root, batch, extra=(), instance=None):
    from h2r_pipeline.definitions import BATCH_ASSET_MODULES

    if instance is None:
        instance = dg.DagsterInstance.ephemeral()
    if not instance.has_dynamic_partition(video_batches.name, batch):
        instance.add_dynamic_partitions(video_batches.name, [batch])  # what the UI dialog does
    return dg.materialize(
        [*dg.load_assets_from_modules(BATCH_ASSET_MODULES), *extra], partition_key=batch,
        instance=instance,
        resources={"io_manager": ParquetIOManager(root=str(root)),
                   "paths": H2RPaths(root=str(root)), "profile": H2RProfile(name="smoke")},
        raise_on_error=False,
    )


@pytest.mark.parametrize("batch", ["../../escape", "bad name!", "ünï", "-lead"])
def test_partition_added_through_the_api_is_refused_before_reading_or_writing(tmp_path, batch):
    root = tmp_path / "deep" / "data"
    (root / "raw").mkdir(parents=True)
    outside = tmp_path / "escape"  # where ../../escape points from data/raw/
    outside.mkdir()
    write_moving_square_video(outside / "a.mp4")
    (outside / "annotations.csv").write_text(
        "video_id,file,action,object,target,command,split\na,a.mp4,pick,red block,,"
        "pick red block up,test\n")
    before = _files_under(tmp_path)
    result = _materialise_batch_assets(root, batch)
    assert not result.success
    failures = [e for e in result.all_events if e.is_step_failure]
    assert failures, "no step failed"
    messages = " ".join(e.event_specific_data.error.to_string() for e in failures)
    assert "refused" in messages and "batch name" in messages
    assert _files_under(tmp_path) == before, "something was written"
    assert not (root / "warehouse").exists() and not (root / "artifacts").exists()


def test_a_fan_in_over_every_batch_skips_a_partition_with_an_unsafe_name(tmp_path):
    @dg.asset(partitions_def=video_batches)
    def per_batch(context) -> pd.DataFrame:
        return pd.DataFrame({"batch": [context.partition_key]})

    @dg.asset(ins={"per_batch": dg.AssetIn(partition_mapping=dg.AllPartitionMapping())})
    def every_batch(per_batch: pd.DataFrame) -> pd.DataFrame:
        return per_batch

    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, ["good", "../../escape"])
    resources = {"io_manager": ParquetIOManager(root=str(tmp_path))}
    assert dg.materialize([per_batch], partition_key="good", instance=instance,
                          resources=resources).success
    result = dg.materialize([per_batch, every_batch], selection=[every_batch], instance=instance,
                            resources=resources)
    assert result.success
    table = pd.read_parquet(partition_file(tmp_path / "warehouse", "every_batch", None))
    assert table["batch"].tolist() == ["good"]


def test_cli_synth_refuses_a_batch_name_that_escapes(tmp_path, capsys):
    root = tmp_path / "data"
    code = cli.main(["--data-root", str(root), "synth", "--batch", "../../synth_escape",
                     "--videos", "1", "--size", "64x48"])
    assert code == 2
    assert "refused" in capsys.readouterr().err
    assert _files_under(tmp_path) == []


# --- 3. h2r query is read-only --------------------------------------------------------------

def _warehouse_with_a_table(root):
    from h2r_pipeline.storage.catalog import Catalog, LineageRecord
    from h2r_pipeline.storage.io_manager import write_table

    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    path = partition_file(cat.warehouse, "keyframes", "b")
    digest = write_table(pd.DataFrame({"video_id": ["a", "b"]}), path, "b")
    cat.record([LineageRecord(run_id="r1", asset="keyframes", partition="b", kind="table",
                              code_version="v", output_path=str(path), sha256=digest, row_count=2,
                              started_at=1.0, finished_at=2.0)], refresh=["keyframes"])
    return cat, path


def _query(root, sql, capsys):
    code = cli.main(["--data-root", str(root), "query", sql, "--format", "csv"])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_query_reads_views_and_lineage(tmp_path, capsys):
    _warehouse_with_a_table(tmp_path)
    code, out, _ = _query(tmp_path, "SELECT count(*) AS n FROM keyframes", capsys)
    assert code == 0 and out.split() == ["n", "2"]
    code, out, _ = _query(tmp_path, "SELECT run_id FROM lineage", capsys)
    assert code == 0 and out.split() == ["run_id", "r1"]
    code, out, _ = _query(tmp_path, "PIVOT keyframes ON video_id USING count(*)", capsys)
    assert code == 0 and out.split()[0] == "partition,a,b"


@pytest.mark.parametrize("sql", [
    "COPY (SELECT 'pwned' AS video_id) TO '{table}' (FORMAT parquet)",
    "COPY (SELECT 'pwned' AS video_id) TO '{table}' (FORMAT parquet, USE_TMP_FILE false)",
    "SELECT 1; COPY (SELECT 'pwned' AS video_id) TO '{table}' (FORMAT parquet)",
    "EXPORT DATABASE '{root}/export'",
    "DROP TABLE lineage",
    "DELETE FROM lineage",
    "CREATE TABLE t AS SELECT 1",
    "INSTALL httpfs",
    "LOAD httpfs",
    "SET enable_external_access = true",
    "ATTACH '{root}/other.duckdb' (READ_WRITE)",
    "CALL pragma_version()",
])
def test_query_refuses_statements_that_write_or_reconfigure(tmp_path, capsys, sql):
    cat, table = _warehouse_with_a_table(tmp_path)
    import duckdb

    other = duckdb.connect(str(tmp_path / "other.duckdb"))
    other.execute("CREATE TABLE keep AS SELECT 1 AS x")
    other.close()
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    code, _, err = _query(tmp_path, sql.format(table=table, root=tmp_path), capsys)
    assert code == 1 and "refused" in err and "read-only" in err
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert after == before
    con = duckdb.connect(str(tmp_path / "other.duckdb"), read_only=True)
    assert con.execute("SELECT x FROM keep").fetchall() == [(1,)]
    con.close()


@pytest.mark.parametrize("sql", [
    "SELECT * FROM read_csv('/etc/passwd')",
    "SELECT * FROM read_text('/etc/passwd')",
    "SELECT * FROM glob('/root/*')",
    "SELECT * FROM glob('{root}/*')",
    "SELECT * FROM read_blob('{root}/other.parquet')",
    "SELECT * FROM read_blob('{root}/h2r.duckdb.lock')",
    "SELECT * FROM read_parquet('{root}/warehouse/keyframes/../../other.parquet')",
    "SELECT * FROM 'https://example.com/x.parquet'",
])
def test_query_cannot_read_outside_the_warehouse_views(tmp_path, capsys, sql):
    _warehouse_with_a_table(tmp_path)
    pd.DataFrame({"secret": [1]}).to_parquet(tmp_path / "other.parquet")
    code, out, err = _query(tmp_path, sql.format(root=tmp_path), capsys)
    assert code == 1, out[:300]
    assert "disabled" in err or "Permission" in err


def test_a_read_only_catalog_connection_stays_read_only_with_a_journal(tmp_path):
    import duckdb

    from h2r_pipeline.storage.catalog import LineageRecord

    cat, path = _warehouse_with_a_table(tmp_path)
    cat.record([LineageRecord(run_id="r2", asset="keyframes", partition="b", kind="table",
                              code_version="v", output_path=str(path), sha256="x", row_count=2,
                              started_at=3.0, finished_at=4.0)], defer=True)
    assert cat.pending.exists()
    with cat.connect(read_only=True) as con, pytest.raises(duckdb.Error, match="read-only"):
        con.execute("DELETE FROM lineage")
    assert cat.pending.exists()
    assert sorted(cat.query("SELECT run_id FROM lineage")["run_id"]) == ["r1", "r2"]


# --- 2. caches key on content -------------------------------------------------------------

def test_a_replaced_video_of_the_same_length_gets_its_own_keyframes_and_crops(tmp_path):
    import shutil

    import cv2
    import numpy as np
    from robustness_checks import write_batch

    from h2r_pipeline.defs.objects import hand_object_crops
    from h2r_pipeline.video_understanding.hoi import detection as hoi

    root, batch = tmp_path / "data", "swap"
    write_batch(root / "raw" / batch, n_videos=2, n_frames=24)
    instance = dg.DagsterInstance.ephemeral()
    assert _materialise_batch_assets(root, batch, [hand_object_crops], instance).success
    shutil.copyfile(root / "raw" / batch / "v001.mp4", root / "raw" / batch / "v000.mp4")
    result = _materialise_batch_assets(root, batch, [hand_object_crops], instance)
    assert result.success
    for asset in ("keyframes", "hand_object_crops"):
        meta = result.asset_materializations_for_node(asset)[0].metadata
        assert meta["reused"].value is False, f"{asset}: the stored table was reused"

    kf = pd.read_parquet(partition_file(root / "warehouse", "keyframes", batch))
    kf = kf[kf["video_id"] == "v000"]
    assert len(kf)
    for row in kf.itertuples():  # each keyframe is the new clip's frame, not the old video's
        diff = np.abs(cv2.imread(row.path).astype(int) - cv2.imread(row.clip_frame_path).astype(int))
        assert diff.max() == 0, f"{row.path}: differs from its clip frame by {diff.mean():.1f}"
    crops = pd.read_parquet(partition_file(root / "warehouse", "hand_object_crops", batch))
    crops = crops[crops["video_id"] == "v000"]
    clips = pd.read_parquet(partition_file(root / "warehouse", "downsampled_clips", batch))
    frame_of = dict(zip(clips[clips["video_id"] == "v000"]["frame_index"],
                        clips[clips["video_id"] == "v000"]["path"], strict=True))
    assert len(crops)
    for row in crops.itertuples():
        want = hoi.crop(cv2.imread(frame_of[row.frame_index]), (row.x1, row.y1, row.x2, row.y2))
        assert np.array_equal(cv2.imread(row.crop_path), want), f"{row.crop_path}: stale crop"


def test_cached_keyframe_rows_round_trip_exactly(tmp_path):
    from h2r_pipeline.storage.artifacts import read_records, write_records

    rows = [{"timestamp": 1 / 3, "score": 0.1 + 0.2, "n": np.int64(3), "x": np.float32(0.7)}]
    write_records(tmp_path / "r.json", rows)
    back = read_records(tmp_path / "r.json")
    assert back[0]["timestamp"] == 1 / 3 and back[0]["score"] == 0.1 + 0.2
    assert back[0]["n"] == 3 and back[0]["x"] == float(np.float32(0.7))


def test_a_resumed_keyframes_run_writes_the_same_table(tmp_path):
    """The cache hit path (rows read back from keyframes.json) gives the table bit for bit."""
    import os

    from robustness_checks import write_batch

    from h2r_pipeline.storage.atomic import sha256_file

    root, batch = tmp_path / "data", "resume"
    write_batch(root / "raw" / batch, n_videos=2, n_frames=24)
    assert _materialise_batch_assets(root, batch).success
    table = partition_file(root / "warehouse", "keyframes", batch)
    first = sha256_file(table)
    os.environ["H2R_RECOMPUTE"] = "keyframes"  # the table is recomputed from the folder caches
    try:
        result = _materialise_batch_assets(root, batch)
    finally:
        del os.environ["H2R_RECOMPUTE"]
    assert result.success
    assert result.asset_materializations_for_node("keyframes")[0].metadata["reused"].value is False
    assert sha256_file(table) == first


# --- 6. kills and leftovers -----------------------------------------------------------------

class _Killed(Exception):
    """Stands for SIGKILL at a chosen point of the IO manager's write."""


def _lineage_of(root):
    from h2r_pipeline.storage.catalog import Catalog

    return Catalog(root / "h2r.duckdb", root / "warehouse").query(
        "SELECT asset, partition, sha256 FROM lineage WHERE kind = 'table'")


@pytest.mark.parametrize("when", ["before_rename", "after_rename"])
def test_a_kill_around_the_parquet_rename_never_shows_a_table_without_lineage(
        tmp_path, monkeypatch, when):
    from h2r_pipeline.storage import io_manager
    from h2r_pipeline.storage.atomic import sha256_file

    real_publish = io_manager.publish_file

    def killed(staged, target):
        if when == "after_rename":
            real_publish(staged, target)
        raise _Killed(when)

    @dg.asset
    def things() -> pd.DataFrame:
        return pd.DataFrame({"x": [1, 2, 3]})

    monkeypatch.setattr(io_manager, "publish_file", killed)
    result = dg.materialize([things], resources={"io_manager": ParquetIOManager(root=str(tmp_path))},
                            raise_on_error=False)
    assert not result.success
    path = partition_file(tmp_path / "warehouse", "things", None)
    lineage = _lineage_of(tmp_path)
    assert lineage["asset"].tolist() == ["things"]  # committed before the rename
    if when == "before_rename":
        assert not path.exists()
        with pytest.raises(Exception, match="things"):
            cli_catalog_query(tmp_path, "SELECT * FROM things")
    else:  # the visible table has its lineage row, and h2r query shows both
        assert lineage["sha256"].tolist() == [sha256_file(path)]
        assert cli_catalog_query(tmp_path, "SELECT sum(x) AS s FROM things")["s"].tolist() == [6]
    assert not [p for p in (tmp_path / "warehouse").rglob(".tmp-*")]


def cli_catalog_query(root, sql):
    from h2r_pipeline.storage.catalog import Catalog

    return Catalog(root / "h2r.duckdb", root / "warehouse").query(sql)


def test_stale_temporaries_of_killed_writers_are_removed_by_the_next_writer(tmp_path):
    import os
    import time

    from h2r_pipeline.storage.artifacts import atomic_dir
    from h2r_pipeline.storage.io_manager import write_table

    folder = tmp_path / "artifacts" / "keyframes" / "b"
    warehouse = tmp_path / "warehouse" / "keyframes"
    old = time.time() - 2 * 3600
    stale = [folder / ".tmp-v000-abc", folder / ".tmp-old-v001-12", folder / ".tmp-v002.lock",
             warehouse / ".tmp-xyz.parquet"]
    fresh = [folder / ".tmp-v003-live", warehouse / ".tmp-live.parquet"]
    for p in stale + fresh:
        p.parent.mkdir(parents=True, exist_ok=True)
        if p.suffix in (".lock", ".parquet"):
            p.write_bytes(b"x" * 100)
        else:
            p.mkdir()
            (p / "000001.png").write_bytes(b"x" * 1000)
            os.utime(p / "000001.png", (old, old))
    for p in stale:
        os.utime(p, (old, old))
    with atomic_dir(folder / "v009", "k") as tmp:
        (tmp / "a.txt").write_text("a")
    write_table(pd.DataFrame({"x": [1]}), warehouse / "b.parquet", "b")
    assert [p for p in stale if p.exists()] == []
    assert all(p.exists() for p in fresh)  # maybe another run's work in progress
    # one swap lock per folder, not a lock file per item
    assert sorted(p.name for p in folder.iterdir() if p.name.endswith(".lock")) == [".swap.lock"]


# --- 4. training killed in each phase resumes mid-phase -------------------------------------

TRAIN_KILLED = Path(__file__).with_name("train_killed.py")
SMALL_ENV = {"n_objects": 19, "max_steps": 40}


def _rl_config():
    from dataclasses import replace

    from h2r_pipeline.robot_imitation.rl_configs import default_config

    return replace(default_config("td3"), net_arch=(16, 16), checkpoint_every=40,
                   log_every=50, learning_starts=50, buffer_size=2_000, batch_size=16,
                   demo_episodes=4, demo_noise=0.1, bc_updates=40, critic_warmup_updates=10,
                   checkpoint_seconds=0.0)


def _train(out, monkeypatch=None):
    from h2r_pipeline.robot_imitation import training as T

    return T.train_policy("reach", "td3", _rl_config(), out, seed=0, total_steps=120,
                          env_kwargs=SMALL_ENV)


@pytest.fixture(scope="module")
def uninterrupted_phases(tmp_path_factory):
    """The demonstrations and behaviour-cloned actor of an uninterrupted run."""
    from h2r_pipeline.robot_imitation import checkpoints

    out = tmp_path_factory.mktemp("rl_reference")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(checkpoints.PhaseStore, "clear", lambda self: None)
        _train(out)
    store = checkpoints.PhaseStore(out)
    return store.load("demonstrations"), store.load("behaviour_cloning")


def _killed_run(out, phase, nth):
    import json
    import subprocess
    import sys

    from h2r_pipeline.robot_imitation.rl_configs import config_to_dict

    proc = subprocess.run(
        [sys.executable, str(TRAIN_KILLED), str(out), json.dumps(config_to_dict(_rl_config())),
         phase, str(nth)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == -9, f"not killed (exit {proc.returncode}):\n{proc.stderr[-3000:]}"


@pytest.mark.parametrize("phase,nth,done", [("demonstrations", 2, 2),
                                            ("behaviour_cloning", 2, 8)])
def test_training_killed_in_a_pre_td3_phase_resumes_mid_phase_and_matches(
        tmp_path, monkeypatch, uninterrupted_phases, phase, nth, done):
    from h2r_pipeline.robot_imitation import checkpoints

    _killed_run(tmp_path, phase, nth)
    store = checkpoints.PhaseStore(tmp_path)
    saved = store.load(phase)
    assert saved["done"] == done  # killed right after that save, mid-phase
    assert not (tmp_path / "policy").exists()

    loaded = {}
    real_load = checkpoints.PhaseStore.load

    def recording_load(self, name):
        state = real_load(self, name)
        loaded.setdefault(name, None if state is None else state["done"])
        return state

    monkeypatch.setattr(checkpoints.PhaseStore, "load", recording_load)
    monkeypatch.setattr(checkpoints.PhaseStore, "clear", lambda self: None)
    result = _train(tmp_path)
    assert loaded[phase] == done  # resumed where it was killed, not from the start
    assert result.steps == 120 and (tmp_path / "policy").is_dir()

    demos, bc = store.load("demonstrations"), store.load("behaviour_cloning")
    ref_demos, ref_bc = uninterrupted_phases
    assert len(demos["demos"]) == len(ref_demos["demos"])
    for got, want in zip(demos["demos"], ref_demos["demos"], strict=True):
        for key in ("obs", "action", "reward"):
            assert np.array_equal(got[key], want[key]), f"demonstration {key} differs"
    assert bc["done"] == ref_bc["done"] == 40
    for name, tensor in bc["actor"].items():
        assert (tensor == ref_bc["actor"][name]).all(), f"behaviour-cloned {name} differs"


def test_training_killed_in_the_td3_phase_resumes_from_its_step_checkpoint(tmp_path):
    import json

    from h2r_pipeline.robot_imitation.checkpoints import latest_checkpoint

    _killed_run(tmp_path, "td3", 1)
    ckpt = latest_checkpoint(tmp_path)
    assert ckpt is not None
    at_kill = json.loads((ckpt / "state.json").read_text())["steps"]
    assert 0 < at_kill < 120  # a short run checkpoints before its end (4 per run at least)
    result = _train(tmp_path)
    assert result.resumed_from_steps == at_kill and result.steps == 120


def test_td3_policies_trains_the_smoke_configuration_under_the_smoke_profile():
    from h2r_pipeline.robot_imitation import rl_configs as T

    config, name = T.asset_config("smoke", "td3", "fast")
    assert name == "smoke" and config == T.profile_config("smoke", "td3")
    assert config.demo_episodes <= 3 and config.bc_updates <= 200
    config, name = T.asset_config("quick", "td3", "fast")
    assert name == "fast" and config == T.TD3Config.fast()


# --- 5. variable-frame-rate videos --------------------------------------------------------

@pytest.mark.parametrize("suffix", [".mkv", ".mp4"])
def test_a_variable_frame_rate_video_is_accepted_and_timed_from_its_stream(tmp_path, suffix):
    from vfr_videos import write_vfr_video

    from h2r_pipeline.video_understanding.video.video_io import iter_frames, probe_video

    path = tmp_path / f"vfr{suffix}"
    want = write_vfr_video(path, n_frames=45)
    info = probe_video(path)  # the .mkv was rejected as truncated (header promised 91 frames)
    assert info.frame_count == 45
    assert abs(info.duration_s - (want[-1] + 0.1)) < 0.15
    got = list(iter_frames(path))
    assert len(got) == 45
    for (index, ts, frame), expected in zip(got, want, strict=True):
        assert abs(ts - expected) < 0.001, f"frame {index}: {ts:.4f} s, recorded {expected:.4f} s"
        assert abs(int(frame[0, 0, 0]) - (4 * index + 10)) <= 6  # the frame's own content


def test_a_truly_truncated_matroska_file_is_still_rejected(tmp_path):
    from vfr_videos import write_vfr_video

    from h2r_pipeline.video_understanding.video.video_io import VideoError, probe_video

    path = tmp_path / "cut.mkv"
    write_vfr_video(path, n_frames=45)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(VideoError, match="truncated"):
        probe_video(path)
