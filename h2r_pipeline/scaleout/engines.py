"""Executor and run configuration for the scale-out engines, as plain dicts.

Every value an engine needs comes from here or from a file in ``deploy/``, so moving from one
machine to a cluster is a change of configuration, not of code. Nothing in this module imports
Ray, Celery or the Kubernetes client; the ``*_defs`` modules feed these dicts to the executors.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from h2r_pipeline.settings import REPO_ROOT

#: Folder of the deployment files (dagster.yaml variants, worker config, k8s executor, image).
DEPLOY_DIR = REPO_ROOT / "deploy"
#: Environment variables a remote step needs to see the same data and profile as the launcher.
FORWARDED_ENV: tuple[str, ...] = ("H2R_DATA_ROOT", "H2R_PROFILE", "DAGSTER_HOME")
#: URI schemes that would name an object store; the warehouse needs a POSIX path today.
OBJECT_STORE_SCHEMES: tuple[str, ...] = ("s3", "gs", "gcs", "az", "abfs", "abfss", "hdfs", "http",
                                         "https")


@dataclass(frozen=True)
class RaySettings:
    """Where the Ray cluster is and what each Dagster step asks of it."""

    #: Ray dashboard address (``http://head:8265``); None lets Ray read ``RAY_ADDRESS``
    address: str | None = None
    #: CPUs reserved by each step's Ray job; steps queue in Ray when the cluster is full
    step_cpus: float = 1.0
    #: GPUs reserved by each step's Ray job (None: none; per-asset tags may ask for more)
    step_gpus: float | None = None
    #: environment variables copied from the launching process into each step
    forwarded_env: tuple[str, ...] = FORWARDED_ENV

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> RaySettings:
        """``H2R_RAY_ADDRESS`` (else ``RAY_ADDRESS``), ``H2R_RAY_STEP_CPUS``, ``H2R_RAY_STEP_GPUS``."""
        env = os.environ if env is None else env
        gpus = env.get("H2R_RAY_STEP_GPUS")
        return cls(
            address=env.get("H2R_RAY_ADDRESS") or env.get("RAY_ADDRESS") or None,
            step_cpus=float(env.get("H2R_RAY_STEP_CPUS", "1")),
            step_gpus=float(gpus) if gpus else None,
        )


@dataclass(frozen=True)
class CelerySettings:
    """The broker and result backend shared by the launcher and every Celery worker."""

    broker: str = "redis://127.0.0.1:6379/0"
    backend: str = "redis://127.0.0.1:6379/1"

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> CelerySettings:
        """``H2R_CELERY_BROKER`` and ``H2R_CELERY_BACKEND`` (Redis URLs)."""
        env = os.environ if env is None else env
        default = cls()
        return cls(broker=env.get("H2R_CELERY_BROKER", default.broker),
                   backend=env.get("H2R_CELERY_BACKEND", default.backend))


def ray_executor_config(settings: RaySettings, runtime_env: dict[str, Any] | None = None
                        ) -> dict[str, Any]:
    """Config of dagster-ray's ``ray_executor``: one Ray job per step.

    The executor reuses the ``RayRunLauncher``'s client when the instance has one, so a
    dagster.yaml that points the launcher at a cluster sends the steps there too.
    """
    ray: dict[str, Any] = {"env_vars": list(settings.forwarded_env), "num_cpus": settings.step_cpus}
    if settings.address:
        ray["address"] = settings.address
    if settings.step_gpus:
        ray["num_gpus"] = settings.step_gpus
    if runtime_env:
        ray["runtime_env"] = runtime_env
    return {"ray": ray}


def celery_executor_config(settings: CelerySettings) -> dict[str, Any]:
    """Config of dagster-celery's ``celery_executor`` (the same block a worker is started with)."""
    return {"broker": settings.broker, "backend": settings.backend}


def celery_worker_yaml(settings: CelerySettings) -> str:
    """The ``-y`` file of ``dagster-celery worker start``: the executor block under ``execution``."""
    lines = ["execution:", "  config:", f"    broker: {settings.broker!r}",
             f"    backend: {settings.backend!r}"]
    return "\n".join(lines) + "\n"


def data_root_run_config(root: str | os.PathLike[str], profile: str | None = None
                         ) -> dict[str, Any]:
    """Run config that points the IO manager and the paths resource at one data root.

    Run config travels with the run, so every remote step writes under the same root whatever
    its own environment says. On a cluster the root must be a filesystem every worker mounts.
    """
    root = check_data_root(root)
    resources: dict[str, Any] = {
        "io_manager": {"config": {"root": root}},
        "paths": {"config": {"root": root}},
    }
    if profile:
        resources["profile"] = {"config": {"name": profile}}
    return {"resources": resources}


def check_data_root(root: str | os.PathLike[str]) -> str:
    """The data root as an absolute path string; an object-store URI is a clear error.

    The warehouse relies on atomic rename, a DuckDB file and a file lock, none of which an
    object store offers (docs/scaling-out.md says what supporting one would take).
    """
    text = os.fspath(root)
    scheme = text.split("://", 1)[0].lower() if "://" in text else ""
    if scheme in OBJECT_STORE_SCHEMES:
        raise ValueError(
            f"data root {text!r}: object-store URIs ({scheme}://) are not supported yet; mount "
            "the bucket or a shared filesystem (NFS, EFS, a ReadWriteMany volume) on every "
            "worker and give its path instead"
        )
    if not text:
        raise ValueError("data root is empty: give an absolute path every worker can read")
    return str(Path(text).resolve())


def partition_tags(partition: str) -> dict[str, str]:
    """The run tags that make a job run one partition."""
    return {"dagster/partition": partition}


def merge_run_config(*configs: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge run-config dicts; later ones win."""
    out: dict[str, Any] = {}
    for cfg in configs:
        for key, value in cfg.items():
            if isinstance(value, Mapping) and isinstance(out.get(key), dict):
                out[key] = merge_run_config(out[key], value)
            else:
                out[key] = dict(value) if isinstance(value, Mapping) else value
    return out


def load_executor_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``execution: config:`` block of a run-config YAML (deploy/k8s-executor.yaml)."""
    import yaml

    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"{p}: cannot read executor config ({e})") from e
    block = (doc or {}).get("execution", {}) if isinstance(doc, dict) else None
    if not isinstance(block, dict) or not isinstance(block.get("config"), dict):
        raise ValueError(f"{p}: expected a mapping 'execution: config: {{...}}'")
    return dict(block["config"])
