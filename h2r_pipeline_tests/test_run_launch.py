"""Runs launched like `make demo` launches them carry the code location's origin."""

import cv2
import dagster as dg
import numpy as np
import pandas as pd

from h2r_pipeline.defs.common import video_batches
from h2r_pipeline.run_launch import DEFINITIONS_MODULE, CodeLocationRuns


def _batch(folder):
    folder.mkdir(parents=True)
    w = cv2.VideoWriter(str(folder / "v0.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 12.0, (96, 72))
    for k in range(24):
        frame = np.full((72, 96, 3), 120, np.uint8)
        cv2.rectangle(frame, (5 + 3 * k, 24), (25 + 3 * k, 44), (40, 200, 90), -1)
        w.write(frame)
    w.release()
    pd.DataFrame([dict(video_id="v0", file="v0.mp4", action="pick", object="red block",
                       target="", command="pick red block up", split="test")]).to_csv(
        folder / "annotations.csv", index=False)


def test_a_launched_run_belongs_to_the_location_and_its_partition(tmp_path, monkeypatch):
    home, root = tmp_path / "home", tmp_path / "data"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    _batch(root / "raw" / "b1")
    monkeypatch.setenv("H2R_DATA_ROOT", str(root))
    instance = dg.DagsterInstance.from_config(str(home))
    instance.add_dynamic_partitions(video_batches.name, ["b1"])
    with CodeLocationRuns(instance) as location:
        ok = location.run("video_prep_job", partition="b1")
        bad = location.run("video_prep_job", partition="b1",
                           run_config={"ops": {"keyframes": {"config": {"min_gap": -5}}}})
    assert ok.success and not ok.errors
    run = instance.get_run_by_id(ok.run_id)
    assert run.remote_job_origin is not None  # what "Re-execute" in the UI needs
    assert run.remote_job_origin.location_name == DEFINITIONS_MODULE
    assert run.tags["dagster/partition"] == "b1"
    assert instance.get_latest_materialization_event(dg.AssetKey("keyframes")).run_id == ok.run_id
    assert not bad.success and bad.errors
