"""The per-batch assets on a loopback Redis + Celery worker through dagster-celery."""

import pytest

from h2r_pipeline.scaleout import launch
from h2r_pipeline.scaleout.engines import data_root_run_config

pytestmark = [pytest.mark.scaleout, pytest.mark.timeout(180)]

JOB = "video_prep_job"


def _celery_job(settings) -> launch.JobTarget:
    return launch.JobTarget("h2r_pipeline.scaleout.celery_defs", "job",
                            {"broker": settings.broker, "backend": settings.backend, "name": JOB})


def test_one_partition_on_celery_writes_what_the_in_process_run_writes(
        tiny_batch, copy_batch, celery_settings, scaleout_instance, scaleout_helpers):
    local_root, batch = tiny_batch
    celery_root = copy_batch(batch)
    scaleout_helpers.in_process(local_root, batch)
    scaleout_helpers.add_partitions(scaleout_instance, batch)

    run = launch.execute_partition(_celery_job(celery_settings), scaleout_instance, batch,
                                   data_root_run_config(celery_root, profile="smoke"))

    assert run.success, run.error
    messages = scaleout_helpers.engine_messages(scaleout_instance, run.run_id)
    assert sum("in celery worker" in m for m in messages) == 3, messages
    scaleout_helpers.assert_same(scaleout_helpers.snapshot(local_root, batch),
                                 scaleout_helpers.snapshot(celery_root, batch))


def test_three_partition_runs_launched_at_once_on_celery_are_all_written(
        tiny_batch, copy_batch, celery_settings, scaleout_instance, scaleout_helpers):
    from h2r_pipeline.storage.catalog import Catalog

    names = ["celery_a", "celery_b", "celery_c"]
    root = copy_batch(names[0])
    for name in names[1:]:
        copy_batch(name, root)
    scaleout_helpers.add_partitions(scaleout_instance, *names)

    runs = launch.execute_partitions_at_once(_celery_job(celery_settings),
                                             scaleout_instance.root_directory, names,
                                             data_root_run_config(root, profile="smoke"))

    assert [r.success for r in runs] == [True] * 3, [r.error for r in runs]
    assert len({r.run_id for r in runs}) == 3
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    counts = cat.query("SELECT partition, count(*) AS n FROM keyframes GROUP BY 1 ORDER BY 1")
    assert counts["partition"].tolist() == names
    videos = cat.query("SELECT partition, count(*) AS n FROM raw_videos GROUP BY 1 ORDER BY 1")
    assert videos["n"].tolist() == [3, 3, 3]
    lineage = cat.query("SELECT partition, count(DISTINCT asset) AS n FROM lineage "
                        "WHERE kind = 'table' GROUP BY 1 ORDER BY 1")
    # raw_videos, rejected_videos, annotations, downsampled_clips, keyframes
    assert lineage["n"].tolist() == [5, 5, 5]
