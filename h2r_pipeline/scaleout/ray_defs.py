"""The pipeline on Ray: every step a Ray job, RL training a Pipes Ray job with one actor per seed.

Load with ``dagster dev -m h2r_pipeline.scaleout.ray_defs`` (or point a workspace at it). The
cluster comes from ``H2R_RAY_ADDRESS`` / ``RAY_ADDRESS`` (the dashboard URL) or, when the
instance uses ``RayRunLauncher`` (deploy/dagster-ray.yaml), from the launcher's address.
"""

from __future__ import annotations

import functools

import dagster as dg
from dagster_ray import ray_executor

from h2r_pipeline.defs.common import robot_actions
from h2r_pipeline.scaleout.engines import RaySettings, ray_executor_config
from h2r_pipeline.scaleout.ray_training import RayTrainingCluster, ray_trained_policy
from h2r_pipeline.scaleout.wiring import definitions_on

#: The RL training step only waits on its Pipes job, so it runs in the run worker rather than
#: holding a Ray CPU that the training actors need.
ray_policy_job = dg.define_asset_job(
    "ray_policy_job",
    selection=[ray_trained_policy],
    partitions_def=robot_actions,
    executor_def=dg.in_process_executor,
    description="Train one robot primitive on the Ray cluster through Dagster Pipes.",
)


@functools.lru_cache(maxsize=8)
def build_defs(settings: RaySettings) -> dg.Definitions:
    """The default location's Definitions on ``ray_executor``, plus RL training on Ray."""
    executor = ray_executor.configured(ray_executor_config(settings), name="h2r_ray")
    return definitions_on(
        executor,
        dg.Definitions(
            assets=[ray_trained_policy],
            jobs=[ray_policy_job],
            resources={"ray_cluster": RayTrainingCluster(address=settings.address or "")},
        ),
    )


defs = build_defs(RaySettings.from_env())


def job(name: str = "video_batch_job", address: str | None = None,
        step_cpus: float = 1.0) -> dg.JobDefinition:
    """Job ``name`` on a given cluster (a target for ``dg.build_reconstructable_job``)."""
    return build_defs(RaySettings(address=address, step_cpus=step_cpus)).resolve_job_def(name)


def policy_job(address: str | None = None) -> dg.JobDefinition:
    """``ray_policy_job`` on a given cluster."""
    return job("ray_policy_job", address)
