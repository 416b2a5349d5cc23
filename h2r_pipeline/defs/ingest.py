"""Ingest: a batch folder of videos -> the accepted videos, the rejections and the ground truth."""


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

INGEST_VERSION = code_version("h2r_pipeline.ingest", "h2r_pipeline.video_understanding.video.video_io")


@dg.multi_asset(
    outs={
        "raw_videos": dg.AssetOut(
            description="Each row is one accepted demonstration video of the batch: file, sha256, "
            "codec, fps, frame count, size, duration and split. No labels: inference reads this "
            "table, ground truth is the separate annotations asset.",
            group_name=GROUP_INGEST,
            code_version=INGEST_VERSION,
            is_required=False,
        ),
        "rejected_videos": dg.AssetOut(
            description="Each row is one file or annotation of the batch that was rejected, with a "
            "named reason (see h2r_pipeline.ingest.REJECTION_REASONS).",
            group_name=GROUP_INGEST,
            code_version=INGEST_VERSION,
            is_required=False,
        ),
        "annotations": dg.AssetOut(
            description="Ground truth of the batch: one row per accepted video that has any label "
            "in annotations.csv (action, object, target, command; empty where unknown; label_note "
            "says what of a row's labels could not be used). Read only "
            "by the evaluation assets and by model training, never by inference.",
            group_name=GROUP_INGEST,
            code_version=INGEST_VERSION,
            is_required=False,
        ),
    },
    partitions_def=video_batches,
    # tools that only need the videos may select raw_videos alone; a run always scans once
    can_subset=True,
    check_specs=[
        dg.AssetCheckSpec(
            "unique_video_ids", asset="raw_videos", blocking=True,
            description="Video ids are unique within a batch.",
        ),
        dg.AssetCheckSpec(
            "readable_videos_in_known_splits", asset="raw_videos", blocking=True,
            description="Every accepted video has fps > 0, >= 2 frames and a known split.",
        ),
    ],
)
def ingest_batch(context: dg.AssetExecutionContext, paths: H2RPaths):
    """Scan ``data/raw/<batch>/``: every good video proceeds, every bad one is a named rejection.

    A batch in which no video was accepted fails the run, naming the batch and the rejection
    counts (the rejections are stored first, so the table shows them).
    """
    batch = context.partition_key
    batch_dir = paths.data.batch_dir(batch)
    if not batch_dir.is_dir():
        raise dg.Failure(f"{batch_dir}: batch folder does not exist")
    outside = ingest.batch_folder_problem(batch_dir, paths.data.root)
    if outside:
        raise dg.Failure(f"batch {batch!r} refused: {outside}")
    selected = [n for n in OUTPUTS if n in context.selected_output_names]
    # an unchanged folder (names, sizes, file contents) is not probed again
    hashes: dict[str, str] = {}
    sources = {str(batch_dir.resolve()): folder_fingerprint(batch_dir, hashes)}
    hits = {name: reuse_stored(context, sources=sources, output_name=name) for name in selected}
    if all(h is not None for h in hits.values()):
        yield from hits.values()
        if "raw_videos" in hits:
            yield from _checks(hits["raw_videos"].value)
        return
    accepted, rejected, labels = ingest.scan_batch(batch_dir, known_sha256=hashes)
    for row in rejected.itertuples():
        context.log.warning(f"rejected {row.file or row.video_id}: {row.reason} ({row.detail})")
    for row in labels[labels["label_note"] != ""].itertuples():
        context.log.warning(f"{row.video_id}: label kept as far as it could be used, video "
                            f"accepted ({row.label_note})")
    context.log.info(f"batch {batch}: {len(accepted)} accepted ({len(labels)} with labels), "
                     f"{ingest.rejection_summary(rejected)}")
    outputs = _outputs(accepted, rejected, labels)
    if "rejected_videos" in selected:
        yield outputs["rejected_videos"]
    if accepted.empty:
        raise _nothing_accepted(batch, batch_dir, rejected)
    for name in ("raw_videos", "annotations"):
        if name in selected:
            yield outputs[name]
    if "raw_videos" in selected:
        yield from _checks(accepted)


OUTPUTS = ("raw_videos", "rejected_videos", "annotations")


def _reason_counts(rejected: pd.DataFrame) -> dict[str, int]:
    counts = rejected["reason"].value_counts().to_dict() if len(rejected) else {}
    return {str(k): int(v) for k, v in counts.items()}


def _outputs(accepted: pd.DataFrame, rejected: pd.DataFrame,
             labels: pd.DataFrame) -> dict[str, dg.Output]:
    """The three tables of a scanned batch, each with its readable metadata."""
    return {
        "rejected_videos": dg.Output(rejected, output_name="rejected_videos", metadata={
            "rejected": len(rejected),
            "reasons": dg.MetadataValue.json(_reason_counts(rejected)),
            "preview": markdown_preview(rejected),
        }),
        "raw_videos": dg.Output(accepted, output_name="raw_videos", metadata={
            "videos": len(accepted),
            "total_video_seconds": float(accepted["duration_s"].sum()) if len(accepted) else 0.0,
            "splits": dg.MetadataValue.json(accepted["split"].value_counts().to_dict()),
            "preview": markdown_preview(accepted.drop(columns=["path", "sha256"])),
        }),
        "annotations": dg.Output(labels, output_name="annotations", metadata={
            "labelled_videos": len(labels),
            "unlabelled_videos": len(accepted) - len(labels),
            "with_command": int((labels["command"] != "").sum()),
            "label_notes": int((labels["label_note"] != "").sum()),
            "actions": dg.MetadataValue.json(
                labels.loc[labels["action"] != "", "action"].value_counts().to_dict()),
            "preview": markdown_preview(labels),
        }),
    }


def _nothing_accepted(batch: str, batch_dir, rejected: pd.DataFrame) -> dg.Failure:
    """The failure of a batch in which no video was accepted, naming the rejection counts."""
    return dg.Failure(
        f"batch {batch!r}: no video was accepted from {batch_dir} "
        f"({ingest.rejection_summary(rejected)}); see rejected_videos for each file's reason",
        metadata={"reasons": dg.MetadataValue.json(_reason_counts(rejected))})


def _checks(accepted: pd.DataFrame):
    dup = sorted(set(accepted["video_id"][accepted["video_id"].duplicated()]))
    yield dg.AssetCheckResult(
        check_name="unique_video_ids", asset_key="raw_videos", passed=not dup,
        metadata={"duplicates": dg.MetadataValue.json(dup)},
    )
    bad = malformed_rows(accepted)
    yield dg.AssetCheckResult(
        check_name="readable_videos_in_known_splits", asset_key="raw_videos",
        passed=not bad, metadata={"bad_videos": dg.MetadataValue.json(bad)},
    )


def malformed_rows(accepted: pd.DataFrame) -> list[str]:
    """Video ids of accepted rows with an unknown split, no frame rate or under two frames."""
    if accepted.empty:
        return []
    bad = accepted[
        ~accepted["split"].isin(list(ingest.SPLITS))
        | (accepted["fps"] <= 0)
        | (accepted["frame_count"] < 2)
    ]
    return bad["video_id"].astype(str).tolist()
