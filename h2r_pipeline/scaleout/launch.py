"""Run partitions of a job on a distributed executor from Python, one or several at once.

``dagster asset materialize -m h2r_pipeline.scaleout.ray_defs --partition B --select '*'`` does
the same from a shell; these helpers are what tests, benchmarks and notebooks call. Several
runs at once each get their own run-worker process, as under Dagster's daemon: Dagster's run
set-up (logging configuration) is not safe to run in several threads of one process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import dagster as dg

from h2r_pipeline.scaleout.engines import partition_tags

RESULT_PREFIX = "H2R_PARTITION_RUN "


@dataclass(frozen=True)
class JobTarget:
    """A job that remote workers rebuild by calling ``module.function(**kwargs)``."""

    module: str
    function: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    def reconstructable(self):
        return dg.build_reconstructable_job(self.module, self.function,
                                            reconstructable_kwargs=dict(self.kwargs))


@dataclass(frozen=True)
class PartitionRun:
    """The outcome of one partition run."""

    partition: str
    run_id: str
    success: bool
    seconds: float
    #: the messages of the first failed steps ("" on success)
    error: str = ""


def execute_partition(target: JobTarget, instance: dg.DagsterInstance, partition: str,
                      run_config: Mapping[str, Any] | None = None,
                      assets: Sequence[str] = ()) -> PartitionRun:
    """Execute one partition of ``target`` on its executor in this process and wait for it.

    ``assets`` limits the run to those asset keys (all of the job's when empty).
    """
    started = time.perf_counter()
    result = dg.execute_job(target.reconstructable(), instance=instance,
                            run_config=dict(run_config or {}), tags=partition_tags(partition),
                            asset_selection=[dg.AssetKey(a) for a in assets] or None)
    error = ""
    if not result.success:
        failures = [e for e in result.all_events if e.is_step_failure or e.is_run_failure]
        error = "; ".join(str(e.message) for e in failures[:3])
    return PartitionRun(partition, result.run_id, bool(result.success),
                        time.perf_counter() - started, error)


def execute_partitions_at_once(target: JobTarget, instance_dir: str | os.PathLike[str],
                               partitions: Sequence[str],
                               run_config: Mapping[str, Any] | None = None,
                               assets: Sequence[str] = (),
                               timeout_s: float = 600) -> list[PartitionRun]:
    """Start one run-worker process per partition at the same time; wait for all of them.

    ``instance_dir`` is the persistent instance (its ``dagster.yaml`` folder) they share.
    A worker still running after ``timeout_s`` is killed with its process group.
    """
    procs = []
    for partition in partitions:
        spec = {"target": asdict(target), "instance_dir": os.fspath(instance_dir),
                "partition": partition, "run_config": dict(run_config or {}),
                "assets": list(assets)}
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "h2r_pipeline.scaleout.launch", json.dumps(spec)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True))
    deadline = time.monotonic() + timeout_s
    runs = []
    try:
        for partition, proc in zip(partitions, procs, strict=True):
            out, _ = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
            runs.append(_parse_result(partition, proc.returncode, out.decode(errors="replace")))
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    return runs


def _parse_result(partition: str, returncode: int, output: str) -> PartitionRun:
    for line in reversed(output.splitlines()):
        if line.startswith(RESULT_PREFIX):
            return PartitionRun(**json.loads(line[len(RESULT_PREFIX):]))
    return PartitionRun(partition, "", False, 0.0,
                        f"run worker exited with {returncode} before reporting:\n{output[-3000:]}")


def main(argv: list[str] | None = None) -> int:
    """Run worker: ``python -m h2r_pipeline.scaleout.launch SPEC_JSON``."""
    spec = json.loads((argv or sys.argv[1:])[0])
    target = JobTarget(**spec["target"])
    with dg.DagsterInstance.from_config(spec["instance_dir"]) as instance:
        run = execute_partition(target, instance, spec["partition"], spec["run_config"],
                                spec.get("assets", ()))
    print(RESULT_PREFIX + json.dumps(asdict(run)), flush=True)
    return 0 if run.success else 1


if __name__ == "__main__":
    sys.exit(main())
