"""The pipeline on Celery: every step a Celery task on a Redis broker, run by any worker.

Start Redis and ``dagster-celery worker start -A dagster_celery.app -y deploy/celery-worker.yaml``
on each worker machine, then load ``-m h2r_pipeline.scaleout.celery_defs``. The broker and
result backend come from ``H2R_CELERY_BROKER`` / ``H2R_CELERY_BACKEND`` and must be the ones
the workers were started with.
"""

from __future__ import annotations

import functools

import dagster as dg
from dagster_celery import celery_executor

from h2r_pipeline.scaleout.engines import CelerySettings, celery_executor_config
from h2r_pipeline.scaleout.wiring import definitions_on


@functools.lru_cache(maxsize=8)
def build_defs(settings: CelerySettings) -> dg.Definitions:
    """The default location's Definitions on ``celery_executor``."""
    return definitions_on(
        celery_executor.configured(celery_executor_config(settings), name="h2r_celery"))


defs = build_defs(CelerySettings.from_env())


def job(name: str = "video_batch_job", broker: str | None = None,
        backend: str | None = None) -> dg.JobDefinition:
    """Job ``name`` on a given broker (a target for ``dg.build_reconstructable_job``); a
    missing broker or backend is taken from the environment as for ``defs``."""
    env = CelerySettings.from_env()
    settings = CelerySettings(broker=broker or env.broker, backend=backend or env.backend)
    return build_defs(settings).resolve_job_def(name)
