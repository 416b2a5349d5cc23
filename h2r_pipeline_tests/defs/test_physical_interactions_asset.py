"""The physical_interactions asset through a real materialisation: a recorded batch's clips
(frames on disk, drawn: no hand MediaPipe finds) get one row each from the real hand models,
and a rendered batch's actions stay with the TSM (an empty table)."""

import json

import cv2
import dagster as dg
import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.defs import objects
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.defs.object_backends import RENDERED_BATCH_MARKER
from h2r_pipeline.storage.io_manager import ParquetIOManager, partition_file
from h2r_pipeline.video_understanding.actions.physical_interaction import PHYSICAL_COLUMNS

FRAMES = {}


@dg.asset(partitions_def=video_batches, name="downsampled_clips")
def stand_in_clips(context) -> pd.DataFrame:
    """Stands in for a batch's F~ frames: two drawn 8-frame clips written as PNG files."""
    return FRAMES[context.partition_key]


def _write_clips(folder, n_videos=2, n_frames=8):
    rng = np.random.default_rng(0)
    rows = []
    for v in range(n_videos):
        for i in range(n_frames):
            img = rng.integers(100, 160, size=(120, 160, 3), dtype=np.uint8)
            cv2.rectangle(img, (40 + 5 * i, 50), (70 + 5 * i, 80), (30, 30, 200), -1)
            path = folder / f"v{v}_{i:03d}.png"
            cv2.imwrite(str(path), img)
            rows.append({"video_id": f"v{v}", "frame_index": i, "path": str(path)})
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def materialised(tmp_path_factory):
    root = tmp_path_factory.mktemp("physical") / "data"
    for batch in ("phone", "synth"):
        (root / "raw" / batch).mkdir(parents=True)
        frames = tmp_path_factory.mktemp(f"frames_{batch}")
        FRAMES[batch] = _write_clips(frames)
    (root / "raw" / "synth" / RENDERED_BATCH_MARKER).write_text("{}")
    resources = {"io_manager": ParquetIOManager(root=str(root)),
                 "paths": H2RPaths(root=str(root)), "profile": H2RProfile(name="smoke")}
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, ["phone", "synth"])
    out = {}
    for batch in ("phone", "synth"):
        res = dg.materialize([stand_in_clips, objects.physical_interactions],
                             partition_key=batch, instance=instance, resources=resources)
        assert res.success
        out[batch] = (pd.read_parquet(partition_file(root / "warehouse", "physical_interactions",
                                                     batch)), res)
    return out


def test_a_recorded_batch_gets_a_row_per_video_with_its_reason(materialised):
    df, res = materialised["phone"]
    assert [c for c in df.columns if c != "partition"] == PHYSICAL_COLUMNS
    assert sorted(df["video_id"]) == ["v0", "v1"]
    # nothing hand-like in the drawn frames: no action, said why, with the facts kept
    assert (df["command"] == "none").all()
    assert df["reason"].str.startswith("a hand in 0 of 8 frames").all()
    assert json.loads(df["facts"].iloc[0])["frames"] == 8
    meta = res.asset_materializations_for_node("physical_interactions")[0].metadata
    assert meta["source"].value == "physical"


def test_a_rendered_batch_keeps_the_tsm(materialised):
    df, res = materialised["synth"]
    assert df.empty and [c for c in df.columns if c != "partition"] == PHYSICAL_COLUMNS
    meta = res.asset_materializations_for_node("physical_interactions")[0].metadata
    assert meta["source"].value == "tsm"
