"""The batch sensor: a new folder under data/raw/ with an annotations.csv becomes a partition."""


import dagster as dg

from h2r_pipeline.defs.common import H2RPaths, video_batches
from h2r_pipeline.storage.names import is_batch_name

ANNOTATIONS = "annotations.csv"


def discover_batches(paths: H2RPaths) -> tuple[list[str], list[str]]:
    """(ready batch names, skipped folder names) under the raw folder, sorted."""
    raw = paths.data.raw
    ready, skipped = [], []
    if not raw.is_dir():
        return ready, skipped
    for folder in sorted(p for p in raw.iterdir() if p.is_dir()):
        if folder.name.startswith("."):
            continue
        if is_batch_name(folder.name) and (folder / ANNOTATIONS).is_file():
            ready.append(folder.name)
        else:
            skipped.append(folder.name)
    return ready, skipped


def make_batch_sensor(job) -> dg.SensorDefinition:
    """A sensor that adds a partition per new batch folder and requests ``job`` for it."""

    @dg.sensor(
        name="new_video_batch_sensor",
        job=job,
        minimum_interval_seconds=30,
        default_status=dg.DefaultSensorStatus.RUNNING,
        description="Adds a video_batches partition for each new folder in data/raw/ that has an "
        "annotations.csv, and requests a run of the per-batch assets for it.",
    )
    def new_video_batch_sensor(context: dg.SensorEvaluationContext, paths: H2RPaths):
        ready, skipped = discover_batches(paths)
        known = set(context.instance.get_dynamic_partitions(video_batches.name))
        new = [b for b in ready if b not in known]
        if not new:
            return dg.SkipReason(
                "no new batch folders" + (f" (skipped: {', '.join(skipped)})" if skipped else "")
            )
        return dg.SensorResult(
            run_requests=[dg.RunRequest(run_key=b, partition_key=b) for b in new],
            dynamic_partitions_requests=[video_batches.build_add_request(new)],
        )

    return new_video_batch_sensor
