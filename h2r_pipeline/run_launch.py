"""Runs of the pipeline's jobs that belong to its code location.

``job.execute_in_process`` records a run without a code-location origin: the UI lists it under
no job, and "Re-execute" fails on it. Here each run is created the way the webserver creates
one (the job's remote snapshot and origin, under the location name ``dagster dev -m
h2r_pipeline.definitions`` gives it) and then executed in this process from the reconstructable
job, so job pages, the timeline and re-execution in ``make ui`` work on it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import dagster as dg

#: the module ``make ui`` serves; ``dagster dev -m MODULE`` names the location after it
DEFINITIONS_MODULE = "h2r_pipeline.definitions"


@dataclass
class LaunchedRun:
    """How a run ended: its id, success, and the failure messages of its failed steps."""

    run_id: str
    success: bool
    errors: list[str] = field(default_factory=list)


class CodeLocationRuns:
    """The pipeline's code location loaded in this process; :meth:`run` executes a job in it.

    Use as a context manager (the location holds the loaded definitions)."""

    def __init__(self, instance: dg.DagsterInstance, module: str = DEFINITIONS_MODULE):
        from dagster._core.remote_origin import InProcessCodeLocationOrigin
        from dagster._core.types.loadable_target_origin import LoadableTargetOrigin

        self.instance = instance
        self.origin = InProcessCodeLocationOrigin(
            LoadableTargetOrigin(executable_path=sys.executable, module_name=module,
                                 working_directory=os.getcwd()),
            location_name=module)
        self.location = None

    def __enter__(self) -> CodeLocationRuns:
        self.location = self.origin.create_location(self.instance)
        return self

    def __exit__(self, *exc) -> None:
        if self.location is not None:
            self.location.cleanup()
            self.location = None

    def run(self, job_name: str, partition: str | None = None,
            run_config: Mapping | None = None,
            asset_selection: Sequence[dg.AssetKey] | None = None,
            tags: Mapping[str, str] | None = None) -> LaunchedRun:
        """Create the run of ``job_name`` (one ``partition``, optional config and asset subset)
        in the instance with the location's origin, and execute it here."""
        from dagster._core.definitions.selector import JobSubsetSelector
        from dagster._core.execution.api import execute_run

        if self.location is None:
            raise RuntimeError("CodeLocationRuns.run outside its `with` block")
        (repo,) = self.location.get_repositories().values()
        selector = JobSubsetSelector(
            location_name=self.location.name, repository_name=repo.name, job_name=job_name,
            op_selection=None,
            asset_selection=list(asset_selection) if asset_selection else None)
        remote_job = self.location.get_job(selector)
        run_config = dict(run_config or {})
        run_tags = {**remote_job.tags, **(tags or {})}
        job_def = self.location.get_reconstructable_job(repo.name, job_name).get_definition()
        if partition is not None:
            from dagster._core.definitions.partitions.context import partition_loading_context

            with partition_loading_context(dynamic_partitions_store=self.instance) as ctx:
                job_def.validate_partition_key(partition, selected_asset_keys=None, context=ctx)
            run_tags.update(job_def.get_tags_for_partition_key(partition,
                                                               selected_asset_keys=None))
        plan = self.location.get_execution_plan(
            remote_job, run_config, step_keys_to_execute=None, known_state=None,
            instance=self.instance)
        snapshot = plan.execution_plan_snapshot
        run = self.instance.create_run(
            job_name=job_name, run_id=None, run_config=run_config,
            resolved_op_selection=None, step_keys_to_execute=snapshot.step_keys_to_execute,
            op_selection=None, status=None, root_run_id=None, parent_run_id=None,
            tags=run_tags, job_snapshot=remote_job.job_snapshot,
            execution_plan_snapshot=snapshot, parent_job_snapshot=remote_job.parent_job_snapshot,
            remote_job_origin=remote_job.get_remote_origin(),
            job_code_origin=remote_job.get_python_origin(),
            asset_selection=frozenset(asset_selection) if asset_selection else None,
            asset_check_selection=None, asset_graph=repo.asset_graph)
        recon = self.location.get_reconstructable_job(repo.name, job_name)
        result = execute_run(recon, run, self.instance, raise_on_error=False)
        errors = [ev.message for ev in result.all_events if ev.is_failure and ev.message]
        return LaunchedRun(result.run_id, result.success, errors)
