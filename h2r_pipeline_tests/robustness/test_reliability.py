"""Regression tests of the reliability and security probes of issue 19, one test per case.

Each test names the probe it keeps: hostile partition names, replaced videos behind a cache,
hostile SQL through ``h2r query``, kills during training and after a rename, variable-frame-rate
videos, and leftovers of killed writers. The README's "Reliability" section lists them.
"""

from __future__ import annotations

import dagster as dg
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
    ready, skipped = discover_batches(H2RPaths(root=str(tmp_path)))
    assert ready == ["good-1"]
    assert sorted(skipped) == sorted(["bad name!", "ünï", "-lead"])


def _materialise_batch_assets(root, batch):
    from h2r_pipeline.definitions import BATCH_ASSET_MODULES

    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])  # what the UI dialog does too
    return dg.materialize(
        dg.load_assets_from_modules(BATCH_ASSET_MODULES), partition_key=batch, instance=instance,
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


def test_cli_synth_refuses_a_batch_name_that_escapes(tmp_path, capsys):
    root = tmp_path / "data"
    code = cli.main(["--data-root", str(root), "synth", "--batch", "../../synth_escape",
                     "--videos", "1", "--size", "64x48"])
    assert code == 2
    assert "refused" in capsys.readouterr().err
    assert _files_under(tmp_path) == []
