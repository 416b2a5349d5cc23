"""Alternative Definitions: the pipeline's own assets, jobs and resources on another executor."""

from __future__ import annotations

import dagster as dg


def definitions_on(executor: dg.ExecutorDefinition, *extra: dg.Definitions) -> dg.Definitions:
    """``h2r_pipeline.definitions.defs`` with ``executor`` in place of its own.

    Assets, checks, jobs (``video_batch_job`` keeps its name), schedules, sensors and resources
    are the default location's objects, so a run here writes exactly what a local run writes;
    a job that names its own executor keeps it.
    """
    from h2r_pipeline.definitions import defs as base

    swapped = dg.Definitions(
        assets=base.assets, asset_checks=base.asset_checks, jobs=base.jobs,
        schedules=base.schedules, sensors=base.sensors, resources=base.resources,
        loggers=base.loggers, metadata=base.metadata, executor=executor,
    )
    return dg.Definitions.merge(swapped, *extra) if extra else swapped
