"""Ingest: a batch folder of demonstration videos -> the accepted manifest and the rejections."""


import dagster as dg
import pandas as pd

from h2r_pipeline import ingest
from h2r_pipeline.defs.common import (
    GROUP_INGEST,
    H2RPaths,
    code_version,
    markdown_preview,
    reuse_stored,
    video_batches,
)
from h2r_pipeline.storage.reuse import folder_fingerprint
from h2r_pipeline.vocabulary import ACTIONS

INGEST_VERSION = code_version("h2r_pipeline.ingest", "h2r_pipeline.video_understanding.video_io")


@dg.multi_asset(
    outs={
        "raw_videos": dg.AssetOut(
            description="Each row is one accepted demonstration video of the batch: file, sha256, "
            "codec, fps, frame count, size, duration and its annotation (action, object, target, "
            "ground-truth command, split).",
            group_name=GROUP_INGEST,
            code_version=INGEST_VERSION,
        ),
        "rejected_videos": dg.AssetOut(
            description="Each row is one file or annotation of the batch that was rejected, with a "
            "named reason (see h2r_pipeline.ingest.REJECTION_REASONS).",
            group_name=GROUP_INGEST,
            code_version=INGEST_VERSION,
        ),
    },
    partitions_def=video_batches,
    can_subset=False,
    check_specs=[
        dg.AssetCheckSpec(
            "unique_video_ids", asset="raw_videos", blocking=True,
            description="Video ids are unique within a batch.",
        ),
        dg.AssetCheckSpec(
            "known_actions_and_readable_videos", asset="raw_videos", blocking=True,
            description="Every accepted video has a known action, fps > 0 and >= 2 frames.",
        ),
    ],
)
def ingest_batch(context: dg.AssetExecutionContext, paths: H2RPaths):
    """Scan ``data/raw/<batch>/``: every good video proceeds, every bad one is a named rejection."""
    batch = context.partition_key
    batch_dir = paths.data.batch_dir(batch)
    if not batch_dir.is_dir():
        raise dg.Failure(f"{batch_dir}: batch folder does not exist")
    # an unchanged folder (names, sizes, mtimes) is not probed or hashed again
    sources = {str(batch_dir.resolve()): folder_fingerprint(batch_dir)}
    hits = [reuse_stored(context, sources=sources, output_name=name)
            for name in ("raw_videos", "rejected_videos")]
    if all(h is not None for h in hits):
        yield from hits
        yield from _checks(hits[0].value)
        return
    accepted, rejected = ingest.scan_batch(batch_dir)
    for row in rejected.itertuples():
        context.log.warning(f"rejected {row.file or row.video_id}: {row.reason} ({row.detail})")
    context.log.info(f"batch {batch}: {len(accepted)} accepted, {len(rejected)} rejected")
    reasons = rejected["reason"].value_counts().to_dict() if len(rejected) else {}
    yield dg.Output(
        accepted,
        output_name="raw_videos",
        metadata={
            "videos": len(accepted),
            "total_video_seconds": float(accepted["duration_s"].sum()) if len(accepted) else 0.0,
            "actions": dg.MetadataValue.json(
                accepted["action"].value_counts().to_dict() if len(accepted) else {}
            ),
            "preview": markdown_preview(
                accepted.drop(columns=["path", "sha256"], errors="ignore")
            ),
        },
    )
    yield dg.Output(
        rejected,
        output_name="rejected_videos",
        metadata={
            "rejected": len(rejected),
            "reasons": dg.MetadataValue.json({str(k): int(v) for k, v in reasons.items()}),
            "preview": markdown_preview(rejected),
        },
    )
    yield from _checks(accepted)


def _checks(accepted: pd.DataFrame):
    dup = sorted(set(accepted["video_id"][accepted["video_id"].duplicated()]))
    yield dg.AssetCheckResult(
        check_name="unique_video_ids", asset_key="raw_videos", passed=not dup,
        metadata={"duplicates": dg.MetadataValue.json(dup)},
    )
    bad = malformed_rows(accepted)
    yield dg.AssetCheckResult(
        check_name="known_actions_and_readable_videos", asset_key="raw_videos",
        passed=not bad, metadata={"bad_videos": dg.MetadataValue.json(bad)},
    )


def malformed_rows(accepted: pd.DataFrame) -> list[str]:
    """Video ids of accepted rows with an unknown action, no frame rate or under two frames."""
    if accepted.empty:
        return []
    bad = accepted[
        ~accepted["action"].isin(list(ACTIONS))
        | (accepted["fps"] <= 0)
        | (accepted["frame_count"] < 2)
    ]
    return bad["video_id"].astype(str).tolist()
