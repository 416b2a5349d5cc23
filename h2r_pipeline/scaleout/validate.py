"""Check deployment files without the services they name: dagster.yaml variants and executor blocks.

``python -m h2r_pipeline.scaleout.validate deploy/dagster-k8s.yaml deploy/k8s-executor.yaml``
checks an instance file against Dagster's instance schema and the config schema of every class
it names (run launcher, coordinator, storages, Postgres), and an executor file against its
executor's schema. ``{env: NAME}`` values must be set in the environment, as at run time.
Nothing connects to Ray, Redis, Postgres or Kubernetes.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Any

import dagster as dg

from h2r_pipeline.scaleout.engines import load_executor_yaml

#: instance sections whose value is {module, class, config}
CLASS_SECTIONS: tuple[str, ...] = (
    "run_launcher", "run_coordinator", "run_storage", "event_log_storage", "schedule_storage",
    "compute_logs", "local_artifact_storage", "scheduler",
)
#: ``storage:`` selector keys and the class that reads each
STORAGE_CLASSES: dict[str, tuple[str, str]] = {
    "postgres": ("dagster_postgres", "DagsterPostgresStorage"),
}
#: executors by the name used in executor files
EXECUTORS: dict[str, tuple[str, str]] = {
    "k8s": ("dagster_k8s", "k8s_job_executor"),
    "celery": ("dagster_celery", "celery_executor"),
    "ray": ("dagster_ray", "ray_executor"),
}


class DeployConfigError(ValueError):
    """A deployment file does not match the schema of what it configures."""


def _check_run_config(job: dg.JobDefinition, run_config: dict, where: str) -> dict[str, Any]:
    """``dg.validate_run_config`` with its error turned into a :class:`DeployConfigError`."""
    try:
        return dg.validate_run_config(job, run_config)
    except dg.DagsterInvalidConfigError as e:
        messages = "; ".join(err.message for err in e.errors)
        raise DeployConfigError(f"{where}: config is invalid: {messages}") from e


@dg.op
def _nothing() -> None:
    """The op of the throwaway jobs below (never executed)."""


def _processed_against(schema: Any, config: Any, where: str) -> dict[str, Any]:
    """Validate ``config`` against a config schema with Dagster's public API: the schema
    becomes the config of an op in a throwaway job, which ``validate_run_config`` checks
    (``{env: NAME}`` values are resolved from the environment, as at run time)."""
    check_op = dg.op(name="check", config_schema=schema)(lambda: None)
    job = dg.GraphDefinition(name="validate_config", node_defs=[check_op]).to_job()
    processed = _check_run_config(job, {"ops": {"check": {"config": config}}}, where)
    return dict(processed["ops"]["check"].get("config") or {})


def validate_class_config(module: str, cls: str, config: Any, where: str) -> dict[str, Any]:
    """Validate ``config`` against ``module.cls.config_type()``; return the processed value."""
    try:
        klass = getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as e:
        raise DeployConfigError(f"{where}: cannot import {module}.{cls} ({e}); is its extra "
                                "installed?") from e
    return _processed_against(klass.config_type(), config if config is not None else {},
                              f"{where}: {module}.{cls}")


def _instance_config(path: Path) -> dict[str, Any]:
    """A dagster.yaml parsed and checked against Dagster's instance schema.

    The one private import of this module: Dagster has no public API that checks an instance
    file without instantiating the classes it names (``DagsterInstance.from_config`` would
    connect to Postgres or Kubernetes), and the instance schema itself is not exported.
    """
    from dagster._core.instance.config import dagster_instance_config

    cfg, _ = dagster_instance_config(str(path.parent), path.name)
    return dict(cfg)


def validate_instance_yaml(path: str | Path) -> dict[str, Any]:
    """Check a dagster.yaml; return the parsed instance config."""
    p = Path(path)
    if not p.is_file():
        raise DeployConfigError(f"{p}: no such file")
    try:
        cfg = _instance_config(p)
    except Exception as e:  # noqa: BLE001 - Dagster raises several types; all mean "invalid"
        raise DeployConfigError(f"{p}: not a valid Dagster instance config ({e})") from e
    for section in CLASS_SECTIONS:
        block = cfg.get(section)
        if block:
            validate_class_config(block["module"], block["class"], block.get("config"),
                                  f"{p}: {section}")
    for key, value in (cfg.get("storage") or {}).items():
        if key in STORAGE_CLASSES:
            module, cls = STORAGE_CLASSES[key]
            validate_class_config(module, cls, value, f"{p}: storage.{key}")
    return dict(cfg)


def validate_executor_yaml(path: str | Path, executor: str) -> dict[str, Any]:
    """Check an ``execution: config:`` file against an executor's schema; return the value."""
    if executor not in EXECUTORS:
        raise DeployConfigError(f"unknown executor {executor!r}; expected one of "
                                f"{', '.join(EXECUTORS)}")
    module, attr = EXECUTORS[executor]
    try:
        block = load_executor_yaml(path)
        executor_def = getattr(importlib.import_module(module), attr)
    except ValueError as e:
        raise DeployConfigError(str(e)) from e
    except ImportError as e:
        raise DeployConfigError(f"{path}: cannot import {module} ({e}); is its extra "
                                "installed?") from e
    job = dg.GraphDefinition(name="validate_executor", node_defs=[_nothing]).to_job(
        executor_def=executor_def)
    processed = _check_run_config(job, {"execution": {"config": block}},
                                  f"{path}: {executor} executor")
    # the processed run config names the executor: {"execution": {<executor name>: config}}
    return dict(processed["execution"].get(executor_def.name) or {})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path,
                        help="dagster*.yaml instance files or *-executor.yaml executor files")
    args = parser.parse_args(argv)
    failed = 0
    for f in args.files:
        try:
            if f.name.endswith("-executor.yaml"):
                validate_executor_yaml(f, f.name.removesuffix("-executor.yaml"))
            else:
                validate_instance_yaml(f)
            print(f"ok      {f}")
        except DeployConfigError as e:
            failed += 1
            print(f"invalid {e}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
