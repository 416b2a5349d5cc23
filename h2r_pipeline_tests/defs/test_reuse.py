"""Unchanged re-runs reuse stored outputs; any change of input, config, code or model recomputes."""

import os
import shutil
from pathlib import Path

import dagster as dg
import pandas as pd
import pytest

from h2r_pipeline.defs import ingest, robot, video
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, reuse_stored, video_batches
from h2r_pipeline.settings import REPO_ROOT
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.storage.io_manager import ParquetIOManager, partition_file, write_table
from h2r_pipeline.storage.reuse import RECOMPUTE_ENV, RECOMPUTE_TAG
from h2r_pipeline_tests.conftest import write_moving_square_video

PREP = [ingest.ingest_batch, video.downsampled_clips, video.keyframes]


def _resources(root: Path) -> dict:
    return {"io_manager": ParquetIOManager(root=str(root)), "paths": H2RPaths(root=str(root)),
            "profile": H2RProfile(name="smoke")}


def _reused(result: dg.ExecuteInProcessResult) -> dict[str, bool]:
    """asset name -> the ``reused`` flag of its materialisation in this run."""
    out = {}
    for ev in result.get_asset_materialization_events():
        m = ev.materialization
        out[m.asset_key.to_user_string()] = m.metadata["reused"].value
    return out


@pytest.fixture
def prep(tiny_batch):
    root, batch = tiny_batch
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])

    def run(assets=PREP, **kw) -> dict[str, bool]:
        res = dg.materialize(assets, partition_key=batch, instance=instance,
                             resources=_resources(root), **kw)
        assert res.success
        return _reused(res)

    first = run()
    assert not any(first.values()) and set(first) == {
        "raw_videos", "rejected_videos", "annotations", "downsampled_clips", "keyframes"}
    return root, batch, run


def test_unchanged_rerun_reuses_every_output_without_rewriting(prep):
    root, batch, run = prep
    tables = {a: partition_file(root / "warehouse", a, batch)
              for a in ("raw_videos", "downsampled_clips", "keyframes")}
    mtimes = {a: p.stat().st_mtime_ns for a, p in tables.items()}
    assert all(run().values())
    assert {a: p.stat().st_mtime_ns for a, p in tables.items()} == mtimes
    lineage = Catalog(root / "h2r.duckdb", root / "warehouse").query(
        "SELECT asset, kind, run_id, sha256, inputs FROM lineage WHERE asset = 'keyframes'")
    tables_rows = lineage[lineage["kind"] == "table"]
    # one lineage row per run, both naming the same stored bytes and inputs
    assert tables_rows["run_id"].nunique() == 2 and tables_rows["sha256"].nunique() == 1
    assert tables_rows["inputs"].nunique() == 1
    # the artifact folders are recorded for the reusing run too (one per video, both runs)
    assert (lineage["kind"] == "artifact").sum() == 2 * 3


def test_changed_video_recomputes_its_dependants(prep):
    root, batch, run = prep
    before = pd.read_parquet(partition_file(root / "warehouse", "raw_videos", batch))
    write_moving_square_video(root / "raw" / batch / "tiny_0001.mp4", n_frames=30, seed=9)
    again = run()
    assert not again["raw_videos"] and not again["downsampled_clips"] and not again["keyframes"]
    after = pd.read_parquet(partition_file(root / "warehouse", "raw_videos", batch))
    changed = before.set_index("video_id")["sha256"] != after.set_index("video_id")["sha256"]
    assert changed.tolist() == [False, True, False]


def test_changed_config_recomputes_only_that_asset(prep):
    _, _, run = prep
    again = run(run_config={"ops": {"keyframes": {"config": {"pixel_threshold": 40}}}})
    assert again["raw_videos"] and again["downsampled_clips"] and not again["keyframes"]
    # back to the previous config: the stored output is now the pixel_threshold=40 one
    assert not run()["keyframes"]


def test_changed_code_version_recomputes(prep):
    _, _, run = prep
    bumped = video.keyframes.map_asset_specs(lambda s: s.replace_attributes(code_version="bumped"))
    again = run([ingest.ingest_batch, video.downsampled_clips, bumped])
    assert again["downsampled_clips"] and not again["keyframes"]


def test_missing_artifact_recomputes_and_restores_it(prep):
    root, batch, run = prep
    kf = pd.read_parquet(partition_file(root / "warehouse", "keyframes", batch))
    victim = Path(kf["path"].iloc[0])
    victim.unlink()
    again = run()
    assert again["downsampled_clips"] and not again["keyframes"]
    assert victim.is_file()


def test_edited_stored_table_recomputes(prep):
    root, batch, run = prep
    path = partition_file(root / "warehouse", "keyframes", batch)
    df = pd.read_parquet(path)
    write_table(df.drop(columns=["partition"]).head(1), path, batch)
    assert not run()["keyframes"]
    assert len(pd.read_parquet(path)) == len(df)


def test_forced_recompute_by_env_and_run_tag(prep, monkeypatch):
    _, _, run = prep
    monkeypatch.setenv(RECOMPUTE_ENV, "keyframes")
    again = run()
    assert again["downsampled_clips"] and not again["keyframes"]
    monkeypatch.delenv(RECOMPUTE_ENV)
    assert not any(run(tags={RECOMPUTE_TAG: "all"}).values())


def test_changed_model_file_recomputes(tmp_path):
    """A model file named in ``files`` is part of the key even when no upstream table changed."""
    model = tmp_path / "model.bin"
    model.write_bytes(b"weights v1")
    calls = []

    @dg.asset(partitions_def=video_batches)
    def scored(context: dg.AssetExecutionContext) -> dg.Output[pd.DataFrame]:
        if (hit := reuse_stored(context, files=[model])) is not None:
            return hit
        calls.append(model.read_bytes())
        return dg.Output(pd.DataFrame({"weights": [model.read_bytes().decode()]}))

    root = tmp_path / "data"
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, ["b"])

    def run() -> bool:
        res = dg.materialize([scored], partition_key="b", instance=instance,
                             resources={"io_manager": ParquetIOManager(root=str(root))})
        assert res.success
        return _reused(res)["scored"]

    assert run() is False and run() is True
    model.write_bytes(b"weights v2")
    assert run() is False
    assert calls == [b"weights v1", b"weights v2"]
    stored = pd.read_parquet(partition_file(root / "warehouse", "scored", "b"))
    assert stored["weights"].tolist() == ["weights v2"]


@pytest.fixture
def execution(tmp_path):
    """command_execution on three fixed commands, with a copy of the committed TD3 policies."""
    root = tmp_path / "data"
    shutil.copytree(REPO_ROOT / "data" / "policies", root / "policies")
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, ["b"])
    resources = _resources(root)
    for action in ("reach", "pick", "move", "put"):
        assert dg.materialize([robot.td3_policies], partition_key=action, instance=instance,
                              resources=resources).success
    commands = pd.DataFrame({"video_id": ["v0", "v1"],
                             "command": ["reach red block", "push red block left"]})
    write_table(commands, partition_file(root / "warehouse", "commands", "b"), "b")

    write_table(pd.DataFrame({"video_id": ["v0"], "command": ["reach red block"]}),
                partition_file(root / "warehouse", "annotations", "b"), "b")

    @dg.asset(partitions_def=video_batches, name="commands")
    def stored_commands() -> pd.DataFrame:
        raise AssertionError("read from the warehouse, never run")

    @dg.asset(partitions_def=video_batches, name="annotations")
    def stored_annotations() -> pd.DataFrame:
        raise AssertionError("read from the warehouse, never run")

    def run() -> bool:
        res = dg.materialize(
            [stored_commands, stored_annotations, robot.td3_policies, robot.command_execution],
            selection=[robot.command_execution], partition_key="b", instance=instance,
            resources=resources,
            run_config={"ops": {"command_execution": {"config": {"n_objects": 4, "videos": 1}}}})
        assert res.success
        return _reused(res)["command_execution"]

    return root, run


def test_command_execution_reuses_and_recomputes_on_policy_or_video_change(execution):
    root, run = execution
    assert run() is False and run() is True
    # the policy file changes while its card (td3_policies) does not
    with open(root / "policies" / "reach" / "policy.json", "a") as fh:
        fh.write("\n")
    assert run() is False and run() is True
    # a deleted rollout video is an artifact of the stored table: recompute, and it is back
    df = pd.read_parquet(partition_file(root / "warehouse", "command_execution", "b"))
    video_path = Path(df["rollout_video"].dropna().iloc[0])
    os.remove(video_path)
    assert run() is False
    assert video_path.is_file()
