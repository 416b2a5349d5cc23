"""RL training on Ray through Dagster Pipes: the resource that reaches the cluster and the asset.

The asset's step only submits a Ray job (``rl_job``) and relays its logs and reported
materialisation; the training itself runs on the cluster, one actor per seed.
"""


import json
import shlex
import sys
from pathlib import Path
from typing import Any

import dagster as dg
import pandas as pd

from h2r_pipeline.defs.common import (
    GROUP_ROBOT,
    H2RPaths,
    H2RProfile,
    markdown_preview,
    robot_actions,
)
from h2r_pipeline.scaleout.rl_job import SEEDS_FILE, TrainingRequest
from h2r_pipeline.settings import N_OBJECTS
from h2r_pipeline.storage.artifacts import source_digest

# read from the source files, not imported: every Ray step process loads these Definitions,
# and importing the trainer (torch, SB3, PyBullet) there would cost seconds per step
RL_JOB_VERSION = source_digest(
    "h2r_pipeline.scaleout.rl_job", "h2r_pipeline.robot_imitation.training",
    "h2r_pipeline.robot_imitation.rl_configs", "h2r_pipeline.robot_imitation.paper_td3",
    "h2r_pipeline.robot_imitation.demonstrations", "h2r_pipeline.robot_imitation.env_factory",
    "h2r_pipeline.robot_imitation.checkpoints", "h2r_pipeline.robot_imitation.policy")


class RayTrainingCluster(dg.ConfigurableResource):
    """The Ray cluster that trains policies: its job API and what each seed actor asks for."""

    #: Ray dashboard / job API address (``http://head:8265``); empty: Ray reads RAY_ADDRESS
    address: str = ""
    #: Python on the cluster's nodes; empty: this process's interpreter (loopback, same image)
    python: str = ""
    cpus_per_seed: float = 1.0
    #: GPUs per seed actor; None: one when the cluster has a GPU
    gpus_per_seed: float | None = None
    #: the job gives up on a wave of seeds after this long
    timeout_s: float = 3600.0
    poll_interval_s: float = 1.0

    def pipes_client(self):
        """A new ``PipesRayJobClient``: a reused one loses the messages of later runs."""
        from dagster_ray import PipesRayJobClient

        return PipesRayJobClient(address=self.address or None, poll_interval=self.poll_interval_s,
                                 forward_termination=True)

    def entrypoint(self) -> str:
        return f"{shlex.quote(self.python or sys.executable)} -m h2r_pipeline.scaleout.rl_job"


class RayTrainingParams(dg.Config):
    """What to train: algorithm and configuration, steps, seeds, env and evaluation."""

    algorithm: str = "td3"
    #: named configuration of ``rl_configs.default_config`` ("paper": Table 4)
    config_name: str = "paper"
    #: JSON object of configuration field overrides, e.g. '{"net_arch": [64, 64]}'
    config_overrides_json: str = "{}"
    #: training steps per seed (0: the run profile's steps for the primitive)
    total_steps: int = 0
    seeds: list[int] = [0]
    n_objects: int = N_OBJECTS
    #: episode length (0: the env's default)
    max_steps: int = 0
    eval_episodes: int = 10


def build_request(params: RayTrainingParams, cluster: RayTrainingCluster, action: str,
                  profile: str, out_dir: Path) -> TrainingRequest:
    """The ``TrainingRequest`` sent to the Ray job as Pipes extras."""
    from h2r_pipeline.robot_imitation.rl_configs import profile_steps

    try:
        overrides = json.loads(params.config_overrides_json or "{}")
    except json.JSONDecodeError as e:
        raise dg.Failure(f"config_overrides_json is not JSON: {e}") from e
    env_kwargs: dict[str, Any] = {"n_objects": params.n_objects}
    if params.max_steps:
        env_kwargs["max_steps"] = params.max_steps
    return TrainingRequest(
        action=action, out_dir=str(out_dir), algorithm=params.algorithm,
        config_name=params.config_name, config_overrides=overrides,
        total_steps=params.total_steps or profile_steps(profile, action),
        seeds=tuple(params.seeds), env_kwargs=env_kwargs, eval_episodes=params.eval_episodes,
        cpus_per_seed=cluster.cpus_per_seed, gpus_per_seed=cluster.gpus_per_seed,
        timeout_s=cluster.timeout_s,
    )


@dg.asset(partitions_def=robot_actions, group_name=GROUP_ROBOT, code_version=RL_JOB_VERSION)
def ray_trained_policy(
    context: dg.AssetExecutionContext,
    config: RayTrainingParams,
    paths: H2RPaths,
    profile: H2RProfile,
    ray_cluster: RayTrainingCluster,
) -> dg.Output[pd.DataFrame]:
    """Each row is one seed of a primitive trained on Ray: its policy folder, steps and
    evaluation in the env; ``best`` marks the seed to deploy."""
    action = context.partition_key
    out_dir = paths.data.artifact_dir("ray_trained_policy", action) / f"run-{context.run_id[:8]}"
    request = build_request(config, ray_cluster, action, profile.value, out_dir)
    invocation = ray_cluster.pipes_client().run(
        context=context,
        submit_job_params={"entrypoint": ray_cluster.entrypoint(), "entrypoint_num_cpus": 0},
        extras=request.to_dict(),
    )
    reported = invocation.get_materialize_result()
    seeds_file = out_dir / SEEDS_FILE
    if not seeds_file.is_file():
        raise dg.Failure(f"{seeds_file}: the Ray job finished without writing its seed table; "
                         "is the data root shared with the cluster?")
    df = pd.DataFrame(json.loads(seeds_file.read_text()))
    return dg.Output(df, metadata={**(reported.metadata or {}),
                                   "preview": markdown_preview(df.drop(columns=["policy_path"]))})
