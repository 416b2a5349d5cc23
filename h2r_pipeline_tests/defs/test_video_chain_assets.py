import dagster as dg
import pandas as pd

from h2r_pipeline.defs import ingest, video
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.storage.io_manager import ParquetIOManager


def _run(root, batch, instance, **run_config):
    assets = dg.load_assets_from_modules([ingest, video])
    return dg.materialize(
        assets,
        partition_key=batch,
        instance=instance,
        resources={
            "io_manager": ParquetIOManager(root=str(root)),
            "paths": H2RPaths(root=str(root)),
            "profile": H2RProfile(name="smoke"),
        },
        run_config=run_config or None,
    )


def test_ingest_downsample_keyframes_end_to_end(tiny_batch):
    root, batch = tiny_batch
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])
    res = _run(root, batch, instance)
    assert res.success
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    assert cat.query("SELECT count(*) AS n FROM raw_videos")["n"][0] == 3
    clips = cat.query("SELECT * FROM downsampled_clips")
    assert set(clips["video_id"]) == {"tiny_0000", "tiny_0001", "tiny_0002"}
    # 24 frames at 12 fps -> 8 fps keeps about two thirds
    per_clip = clips.groupby("video_id").size()
    assert per_clip.between(14, 18).all(), per_clip
    kf = cat.query("SELECT * FROM keyframes")
    assert set(kf["video_id"]) == set(clips["video_id"])
    assert all((root / "artifacts").rglob("*.png"))
    lineage = cat.query("SELECT DISTINCT asset FROM lineage WHERE kind = 'table'")
    assert {"raw_videos", "rejected_videos", "downsampled_clips", "keyframes"} <= set(lineage["asset"])
    checks = [e for e in res.all_events if e.event_type_value == "ASSET_CHECK_EVALUATION"]
    assert checks and all(e.event_specific_data.passed for e in checks)


def test_rerun_of_unchanged_batch_reuses_clip_cache(tiny_batch):
    root, batch = tiny_batch
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])
    assert _run(root, batch, instance).success
    res = _run(root, batch, instance)
    mat = res.asset_materializations_for_node("downsampled_clips")[0]
    assert mat.metadata["reused_from_cache"].value == 3


def test_keyframes_disabled_keeps_every_frame(tiny_batch):
    root, batch = tiny_batch
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])
    res = _run(root, batch, instance, ops={"keyframes": {"config": {"enabled": False}}})
    assert res.success
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    n_frames = cat.query("SELECT count(*) AS n FROM downsampled_clips")["n"][0]
    assert cat.query("SELECT count(*) AS n FROM keyframes")["n"][0] == n_frames


def test_bad_video_is_rejected_and_the_rest_proceed(tiny_batch):
    root, batch = tiny_batch
    folder = root / "raw" / batch
    (folder / "broken.mp4").write_bytes(b"not a video at all")
    ann = pd.read_csv(folder / "annotations.csv", keep_default_na=False)
    ann.loc[len(ann)] = dict(video_id="broken", file="broken.mp4", action="pick",
                             object="red block", target="", command="pick red block up",
                             split="test", seed=9)
    ann.to_csv(folder / "annotations.csv", index=False)
    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [batch])
    assert _run(root, batch, instance).success
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    assert cat.query("SELECT count(*) AS n FROM raw_videos")["n"][0] == 3
    rej = cat.query("SELECT video_id, reason FROM rejected_videos")
    assert rej.to_dict("records") == [{"video_id": "broken", "reason": "not_a_video"}]
