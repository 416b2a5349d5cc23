"""Loopback engines for the scale-out tests: Redis + a Celery worker, and a Ray head.

Each service runs in its own process group on ports picked at start-up (never the defaults)
and is stopped by signalling that group when the test module that uses it ends, so that no
engine keeps memory and CPU through the rest of the suite. A missing extra (``.[ray]``,
``.[celery]``, ``.[k8s]``) or a missing ``redis-server`` skips the tests that need it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import random
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pandas as pd
import pytest

ASSETS = ("raw_videos", "rejected_videos", "downsampled_clips", "keyframes")
#: the per-batch assets that need no model: what the engine tests materialise
PREP_JOB = "video_prep_job"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "scaleout: runs the pipeline on Ray / Celery / Kubernetes configuration "
        "(select with -m scaleout)")


def require(module: str, extra: str) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed: pip install -e '.[{extra}]'")


# ------------------------------------------------------------------------------------------
# Dagster instance
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def scaleout_instance(tmp_path_factory: pytest.TempPathFactory):
    """A persistent (SQLite) Dagster instance: distributed executors refuse ephemeral ones."""
    import dagster as dg

    home = tmp_path_factory.mktemp("dagster_home")
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    with dg.DagsterInstance.from_config(str(home)) as instance:
        yield instance


# ------------------------------------------------------------------------------------------
# Celery
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def redis_port(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    require("dagster_celery", "celery")
    server = shutil.which("redis-server") or "/usr/bin/redis-server"
    if not os.access(server, os.X_OK):
        pytest.skip("redis-server is not installed (make sysdeps installs it)")
    from h2r_pipeline.scaleout import local

    port = local.free_port()
    svc = local.start_redis(port, tmp_path_factory.mktemp("redis"), redis_server=server)
    yield port
    svc.stop()


@pytest.fixture(scope="module")
def celery_settings(redis_port: int, tmp_path_factory: pytest.TempPathFactory,
                    scaleout_instance):
    """Broker settings of a running worker (2 processes) on the session's Redis."""
    from h2r_pipeline.scaleout import local
    from h2r_pipeline.scaleout.engines import CelerySettings

    settings = CelerySettings(broker=f"redis://127.0.0.1:{redis_port}/0",
                              backend=f"redis://127.0.0.1:{redis_port}/1")
    workdir = tmp_path_factory.mktemp("celery")
    svc = local.start_celery_worker(settings, workdir, Path(scaleout_instance.root_directory),
                                    concurrency=2, name=f"h2r-test-{redis_port}")
    yield settings
    svc.stop(grace_s=5)


# ------------------------------------------------------------------------------------------
# Ray
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_ports() -> Iterator:
    """A Ray head (2 CPUs) on loopback; yields its ports (``dashboard_url`` is the job API)."""
    require("dagster_ray", "ray")
    from h2r_pipeline.scaleout import local

    first_worker = random.Random(os.getpid()).randrange(40000, 44000, 100)
    ports = local.RayPorts(gcs=local.free_port(), dashboard=local.free_port(),
                           dashboard_agent=local.free_port(), client_server=local.free_port(),
                           min_worker=first_worker, max_worker=first_worker + 99)
    # Ray's socket paths must stay short: a temp dir directly under /tmp
    temp_dir = Path(tempfile.mkdtemp(prefix="h2r-ray-", dir="/tmp"))
    with pytest.MonkeyPatch.context() as mp:
        # clients must match the head's auth mode (Ray 2.61 enables token auth by default)
        mp.setenv("RAY_AUTH_MODE", "disabled")
        svc = local.start_ray_head(ports, temp_dir, num_cpus=2)
        try:
            yield ports
        finally:
            svc.stop()
            shutil.rmtree(temp_dir, ignore_errors=True)


# ------------------------------------------------------------------------------------------
# data roots and their contents
# ------------------------------------------------------------------------------------------
@pytest.fixture
def copy_batch(tiny_batch) -> Callable[[str, Path | None], Path]:
    """``copy_batch(name, root=None)``: copy the tiny batch as batch ``name`` into ``root``
    (a new data root beside the fixture's when None); returns the data root."""
    src_root, src_batch = tiny_batch

    def _copy(name: str, root: Path | None = None) -> Path:
        root = root or src_root.parent / f"data_{name}"
        shutil.copytree(src_root / "raw" / src_batch, root / "raw" / name)
        return root

    return _copy


def warehouse_snapshot(root: Path, partition: str) -> dict[str, object]:
    """Every per-batch table of ``partition`` (root-relative paths) and artifact file hashes."""
    out: dict[str, object] = {}
    prefix = str(root.resolve())
    for asset in ASSETS:
        df = pd.read_parquet(root / "warehouse" / asset / f"{partition}.parquet")
        for col in df.columns:
            if df[col].dtype == object:
                df[col] = df[col].map(
                    lambda v: v.replace(prefix, "<root>") if isinstance(v, str) else v)
        out[asset] = df
    # cache manifests hash absolute input paths, so they differ between roots by design;
    # dot files are writers' temporaries and locks
    files = sorted(p for p in (root / "artifacts").rglob("*")
                   if p.is_file() and f"/{partition}/" in str(p) and p.name != "manifest.json"
                   and not p.name.startswith("."))
    out["artifact_sha256"] = {str(p.relative_to(root)): _digest(p, prefix) for p in files}
    return out


def _digest(path: Path, prefix: str) -> str:
    """sha256 of a file; JSON side files name absolute paths, so those are made root-relative."""
    data = path.read_bytes()
    if path.suffix == ".json":  # pandas writes "/" as "\\/"
        for form in (prefix, prefix.replace("/", "\\/")):
            data = data.replace(form.encode(), b"<root>")
    return hashlib.sha256(data).hexdigest()


def assert_same_snapshot(a: dict[str, object], b: dict[str, object]) -> None:
    assert a["artifact_sha256"] == b["artifact_sha256"]
    assert a["artifact_sha256"], "no artifacts were written"
    for asset in ASSETS:
        pd.testing.assert_frame_equal(a[asset], b[asset], check_like=False)


def run_in_process(root: Path, partition: str) -> None:
    """The reference: the default location's job, in this process, on an ephemeral instance."""
    import dagster as dg

    from h2r_pipeline.definitions import defs
    from h2r_pipeline.defs.common import video_batches
    from h2r_pipeline.scaleout.engines import data_root_run_config

    instance = dg.DagsterInstance.ephemeral()
    instance.add_dynamic_partitions(video_batches.name, [partition])
    res = defs.resolve_job_def(PREP_JOB).execute_in_process(
        partition_key=partition, instance=instance,
        run_config=data_root_run_config(root, profile="smoke"))
    assert res.success


def add_partitions(instance, *names: str) -> None:
    from h2r_pipeline.defs.common import video_batches

    known = set(instance.get_dynamic_partitions(video_batches.name))
    new = [n for n in names if n not in known]
    if new:
        instance.add_dynamic_partitions(video_batches.name, new)


def step_engine_messages(instance, run_id: str) -> list[str]:
    """The engine and worker messages of a run (where each step was sent)."""
    import dagster as dg

    records = instance.all_logs(run_id)
    kinds = {dg.DagsterEventType.ENGINE_EVENT.value, dg.DagsterEventType.STEP_WORKER_STARTING.value}
    return [r.dagster_event.message or "" for r in records
            if r.dagster_event is not None and r.dagster_event.event_type_value in kinds]


@pytest.fixture
def scaleout_helpers():
    """The helpers above, for the test modules (conftest modules are not imported by name)."""

    class Helpers:
        snapshot = staticmethod(warehouse_snapshot)
        assert_same = staticmethod(assert_same_snapshot)
        in_process = staticmethod(run_in_process)
        add_partitions = staticmethod(add_partitions)
        engine_messages = staticmethod(step_engine_messages)

    return Helpers
