"""Video assets: reduced-frame-rate clips (F -> F~) and keyframes (Eq. 1, F~ -> F^)."""


import dataclasses
import shutil

import dagster as dg
import pandas as pd

from h2r_pipeline.defs.common import (
    GROUP_VIDEO,
    H2RPaths,
    artifact_metadata,
    code_version,
    markdown_preview,
    reuse_stored,
    video_batches,
)
from h2r_pipeline.storage.artifacts import cache_key, content_digests, per_video_records
from h2r_pipeline.video_understanding.video import clips
from h2r_pipeline.video_understanding.video.frames import DownsampleConfig
from h2r_pipeline.video_understanding.video.keyframes import (
    KEYFRAME_COLUMNS,
    KeyframeConfig,
    write_keyframes,
)

CLIPS_VERSION = code_version(
    "h2r_pipeline.video_understanding.video.frames",
    "h2r_pipeline.video_understanding.video.clips",
    "h2r_pipeline.video_understanding.video.video_io",
)
KEYFRAMES_VERSION = code_version("h2r_pipeline.video_understanding.video.keyframes")

#: the rows of one video's keyframes, beside its PNGs (exact floats: see write_records)
KEYFRAMES_JSON = "keyframes.json"

_DS = DownsampleConfig()
_KF = KeyframeConfig()


class DownsampleParams(dg.Config):
    """Frame-rate reduction: match the action model's training rate, drop near-duplicates."""

    target_fps: float = _DS.target_fps
    dedup_threshold: float = _DS.dedup_threshold
    max_side: int | None = _DS.max_side

    def to_domain(self) -> DownsampleConfig:
        return DownsampleConfig(
            target_fps=self.target_fps, dedup_threshold=self.dedup_threshold,
            max_side=self.max_side,
        )


class KeyframeParams(dg.Config):
    """Keyframe extraction of Eq. (1); ``enabled=False`` keeps every frame (ablation)."""

    enabled: bool = _KF.enabled
    pixel_threshold: int = _KF.pixel_threshold
    peak_fraction: float = _KF.peak_fraction
    min_gap: int = _KF.min_gap
    max_keyframes: int | None = _KF.max_keyframes

    def to_domain(self) -> KeyframeConfig:
        return dataclasses.replace(
            _KF, enabled=self.enabled, pixel_threshold=self.pixel_threshold,
            peak_fraction=self.peak_fraction, min_gap=self.min_gap,
            max_keyframes=self.max_keyframes,
        )


@dg.asset(
    partitions_def=video_batches,
    group_name=GROUP_VIDEO,
    code_version=CLIPS_VERSION,
    check_specs=[
        dg.AssetCheckSpec(
            "frame_indices_increase", asset="downsampled_clips", blocking=True,
            description="Within each clip, frame indices strictly increase.",
        )
    ],
)
def downsampled_clips(
    context: dg.AssetExecutionContext,
    config: DownsampleParams,
    paths: H2RPaths,
    raw_videos: pd.DataFrame,
):
    """Each row is one kept frame of a reduced-frame-rate clip F~ (frames are JPEGs under artifacts)."""
    if (hit := reuse_stored(context)) is not None:
        # the whole table is reused, so is every clip folder
        yield dg.Output(hit.value, metadata={
            **hit.metadata, "reused_from_cache": int(hit.value["video_id"].nunique())})
        yield _frame_order_check(hit.value)
        return
    ds = config.to_domain()
    root = paths.data.artifact_dir("downsampled_clips", context.partition_key)
    rows, folders, failed, reused = _downsample_videos(context, paths, raw_videos, ds)
    df = pd.DataFrame(rows, columns=clips.FRAME_COLUMNS)
    yield dg.Output(df, metadata={
        "clips": len(folders), "frames": len(df), "reused_from_cache": reused,
        "failed": dg.MetadataValue.json(failed), "target_fps": ds.target_fps,
        "artifacts_dir": dg.MetadataValue.path(str(root)), "preview": markdown_preview(df),
        **artifact_metadata(folders)})
    yield _frame_order_check(df)


def _downsample_videos(context: dg.AssetExecutionContext, paths: H2RPaths,
                       raw_videos: pd.DataFrame, ds: DownsampleConfig):
    """Each video's reduced clip (``clips.write_clip`` caches its folder): (frame rows, clip
    folders, failed video -> error, clips reused). One bad video never loses the rest."""
    batch = context.partition_key
    rows, folders, failed, reused = [], [], {}, 0
    for i, video in enumerate(raw_videos.itertuples(), start=1):
        key = cache_key(sha256=video.sha256, config=dataclasses.asdict(ds), code=CLIPS_VERSION)
        try:
            out_dir = paths.data.video_dir("downsampled_clips", batch, video.video_id)
            frames, hit = clips.write_clip(video.video_id, video.path, video.fps, out_dir, ds, key)
        except Exception as exc:  # one bad video never loses the rest of the batch
            failed[video.video_id] = str(exc)
            context.log.error(f"{video.path}: downsampling failed: {exc}")
            continue
        reused += hit
        folders.append(out_dir)
        rows.extend(dataclasses.asdict(f) for f in frames)
        context.log.info(
            f"[{i}/{len(raw_videos)}] {video.video_id}: {video.frame_count} -> {len(frames)} frames"
            + (" (cached)" if hit else "")
        )
    return rows, folders, failed, reused


def _frame_order_check(df: pd.DataFrame) -> dg.AssetCheckResult:
    bad = clips_with_unordered_frames(df)
    return dg.AssetCheckResult(
        check_name="frame_indices_increase", passed=not bad,
        metadata={"bad_clips": dg.MetadataValue.json(bad)},
    )


@dg.asset(
    partitions_def=video_batches,
    group_name=GROUP_VIDEO,
    code_version=KEYFRAMES_VERSION,
    check_specs=[
        dg.AssetCheckSpec(
            "every_clip_has_keyframes", asset="keyframes", blocking=True,
            description="Every video with a downsampled clip has at least one keyframe.",
        )
    ],
)
def keyframes(
    context: dg.AssetExecutionContext,
    config: KeyframeParams,
    paths: H2RPaths,
    downsampled_clips: pd.DataFrame,
):
    """Each row is one keyframe of a video, F^ = T_G(f_s(f_t(F~))) (Eq. 1), with its change score."""
    contents = content_digests(downsampled_clips)  # a replaced video keeps its frame paths
    if (hit := reuse_stored(context, sources={"downsampled_clips frames": cache_key(
            **contents)})) is not None:
        yield hit
        yield _keyframes_check(downsampled_clips, hit.value)
        return
    batch, kf = context.partition_key, config.to_domain()
    clip_of = {str(v): g for v, g in downsampled_clips.groupby("video_id", sort=True)}
    items = {v: (paths.data.video_dir("keyframes", batch, v), cache_key(
        frames=list(g.sort_values("frame_index")["path"]), contents=contents[v],
        config=dataclasses.asdict(kf), code=KEYFRAMES_VERSION)) for v, g in clip_of.items()}
    made = per_video_records(
        items, lambda v, tmp, folder: write_keyframes(v, clip_of[v], kf, tmp, folder,
                                                      clips.read_frame),
        KEYFRAMES_JSON, context.log.info)
    _remove_stale(paths.data.artifact_dir("keyframes", batch), {f.name for f in made.folders})
    df = pd.DataFrame(made.rows, columns=KEYFRAME_COLUMNS)
    per_video = df.groupby("video_id").size() if len(df) else pd.Series(dtype=int)
    yield dg.Output(df, metadata={
        "keyframes": len(df), "videos": int(per_video.size),
        "mean_keyframes_per_video": float(per_video.mean()) if len(per_video) else 0.0,
        "enabled": kf.enabled, "preview": markdown_preview(df.drop(columns=["clip_frame_path"])),
        **artifact_metadata(made.folders)})
    yield _keyframes_check(downsampled_clips, df)


def _keyframes_check(clips_df: pd.DataFrame, df: pd.DataFrame) -> dg.AssetCheckResult:
    missing = sorted(set(clips_df["video_id"]) - set(df["video_id"]))
    return dg.AssetCheckResult(
        check_name="every_clip_has_keyframes", passed=not missing,
        metadata={"videos_without_keyframes": dg.MetadataValue.json(missing)},
    )


def _remove_stale(root, keep: set[str]) -> None:
    """Drop per-video folders of videos that are no longer in the batch."""
    if not root.exists():
        return
    for p in root.iterdir():
        if p.is_dir() and not p.name.startswith(".") and p.name not in keep:
            shutil.rmtree(p, ignore_errors=True)


def clips_with_unordered_frames(frames: pd.DataFrame) -> list[str]:
    """Video ids whose frame indices do not strictly increase."""
    return [
        str(v)
        for v, g in frames.groupby("video_id")
        if not (g["frame_index"].is_monotonic_increasing and g["frame_index"].is_unique)
    ]
