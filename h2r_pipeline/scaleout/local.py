"""Loopback services for tests and trials: Redis, a Celery worker and a Ray head on one machine.

Each service runs in its own session (``setsid``), listens on 127.0.0.1 on ports the caller
picks, logs to a file, and is stopped by signalling its process group. Ray's workers put
themselves in new process groups, so ``stop`` also signals the groups of every descendant it
saw at start-up and just before stopping. Nothing here is needed on a real cluster.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from h2r_pipeline.scaleout.engines import CelerySettings, celery_worker_yaml

BIN = Path(sys.executable).parent


class ServiceError(RuntimeError):
    """A service did not come up; the message carries the tail of its log."""


@dataclass
class Service:
    """One started service: its process (a session leader) and its log file."""

    name: str
    process: subprocess.Popen
    log_path: Path
    #: process groups seen below the leader (Ray workers start their own)
    groups: set[int] = field(default_factory=set)

    @property
    def pgid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def log_tail(self, chars: int = 3000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return ""

    def remember_groups(self) -> None:
        """Record the process groups of every descendant (to stop them with the leader)."""
        self.groups |= {_pgid(p) for p in _descendants(self.process.pid)} - {0}

    def stop(self, grace_s: float = 3.0) -> None:
        """SIGTERM the group, then SIGKILL it and every recorded group after ``grace_s``."""
        if self.alive():
            self.remember_groups()
        groups = {self.pgid} | self.groups
        _signal_groups(groups, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=grace_s)
        _signal_groups(groups, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=10)


def venv_env() -> dict[str, str]:
    """This environment with the venv's ``bin`` first on ``PATH``, as after activating it:
    dagster-ray's jobs run ``dagster`` and dagster-celery runs ``celery`` by name."""
    return {**os.environ, "PATH": os.pathsep.join([str(BIN), os.environ.get("PATH", "")])}


def free_port() -> int:
    """An unused TCP port on 127.0.0.1 (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_service(name: str, argv: Sequence[str], log_path: Path,
                  env: dict[str, str] | None = None, cwd: Path | None = None) -> Service:
    """Start ``argv`` in a new session with stdout and stderr to ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(list(argv), stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, cwd=cwd,
                                start_new_session=True)
    return Service(name, proc, log_path)


def wait_until(service: Service, ready: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``ready`` until true; stop the service and raise with its log if it dies or times out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not service.alive():
            break
        with contextlib.suppress(Exception):
            if ready():
                return
        time.sleep(0.25)
    reason = "exited" if not service.alive() else f"not {what} after {timeout_s:.0f} s"
    tail = service.log_tail()
    service.stop()
    raise ServiceError(f"{service.name} {reason}; log {service.log_path}:\n{tail}")


# ------------------------------------------------------------------------------------------
# Redis
# ------------------------------------------------------------------------------------------
def redis_ping(port: int) -> bool:
    with socket.create_connection(("127.0.0.1", port), timeout=1) as s:
        s.sendall(b"PING\r\n")
        return s.recv(16).startswith(b"+PONG")


def start_redis(port: int, workdir: Path, redis_server: str = "redis-server",
                timeout_s: float = 20) -> Service:
    """A throw-away Redis on 127.0.0.1:``port`` (no persistence), data in ``workdir``."""
    workdir.mkdir(parents=True, exist_ok=True)
    argv = [redis_server, "--port", str(port), "--bind", "127.0.0.1", "--save", "",
            "--appendonly", "no", "--dir", str(workdir), "--protected-mode", "yes"]
    svc = start_service("redis-server", argv, workdir / "redis.log")
    wait_until(svc, lambda: redis_ping(port), timeout_s, "answering PING")
    return svc


# ------------------------------------------------------------------------------------------
# Celery worker
# ------------------------------------------------------------------------------------------
def start_celery_worker(settings: CelerySettings, workdir: Path, dagster_home: Path,
                        concurrency: int = 2, name: str = "h2r-test",
                        env: dict[str, str] | None = None, timeout_s: float = 90) -> Service:
    """``dagster-celery worker start`` with the executor block of ``settings``.

    The worker imports the job code from the installed package when a task arrives; its
    instance comes with each task, so ``dagster_home`` only holds dagster-celery's config dir.
    """
    workdir.mkdir(parents=True, exist_ok=True)
    cfg = workdir / "celery-worker.yaml"
    cfg.write_text(celery_worker_yaml(settings))
    argv = [str(BIN / "dagster-celery"), "worker", "start", "-A", "dagster_celery.app",
            "-y", str(cfg), "-n", name, "--loglevel", "INFO", "--",
            f"--concurrency={concurrency}", "--without-heartbeat", "--without-gossip",
            "--without-mingle"]
    full_env = {**venv_env(), **(env or {}), "DAGSTER_HOME": str(dagster_home)}
    log = workdir / "celery-worker.log"
    svc = start_service("celery worker", argv, log, env=full_env, cwd=workdir)
    wait_until(svc, lambda: " ready." in log.read_text(errors="replace"), timeout_s, "ready")
    return svc


# ------------------------------------------------------------------------------------------
# Ray head
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RayPorts:
    """Every port a Ray head opens, kept clear of Ray's defaults and its worker range."""

    gcs: int = 26380
    dashboard: int = 28265
    dashboard_agent: int = 28266
    client_server: int = 20001
    min_worker: int = 30000
    max_worker: int = 30999

    @property
    def dashboard_url(self) -> str:
        return f"http://127.0.0.1:{self.dashboard}"


def _http_ok(url: str) -> bool:
    with urllib.request.urlopen(url, timeout=2) as r:  # noqa: S310 - loopback only
        return 200 <= r.status < 300


def ray_head_argv(ports: RayPorts, temp_dir: Path, num_cpus: int = 2, num_gpus: int = 0
                  ) -> list[str]:
    """The ``ray start --head --block`` command line for a loopback head."""
    return [str(BIN / "ray"), "start", "--head", "--block", f"--port={ports.gcs}",
            "--dashboard-host=127.0.0.1", f"--dashboard-port={ports.dashboard}",
            f"--dashboard-agent-listen-port={ports.dashboard_agent}",
            f"--ray-client-server-port={ports.client_server}",
            f"--min-worker-port={ports.min_worker}", f"--max-worker-port={ports.max_worker}",
            f"--num-cpus={num_cpus}", f"--num-gpus={num_gpus}", "--include-dashboard=true",
            "--disable-usage-stats", f"--temp-dir={temp_dir}", "--node-ip-address=127.0.0.1"]


def start_ray_head(ports: RayPorts, temp_dir: Path, num_cpus: int = 2, num_gpus: int = 0,
                   env: dict[str, str] | None = None, timeout_s: float = 90) -> Service:
    """A Ray head whose job API answers on ``ports.dashboard_url``.

    ``RAY_AUTH_MODE=disabled``: Ray 2.61 turns token auth on by default, which a loopback
    test cluster does not need (clients need the same setting).
    """
    temp_dir.mkdir(parents=True, exist_ok=True)
    full_env = {**venv_env(), "RAY_AUTH_MODE": "disabled", **(env or {})}
    svc = start_service("ray head", ray_head_argv(ports, temp_dir, num_cpus, num_gpus),
                        temp_dir / "ray-head.log", env=full_env)
    wait_until(svc, lambda: _http_ok(f"{ports.dashboard_url}/api/jobs/"), timeout_s,
               "accepting jobs")
    svc.remember_groups()
    return svc


# ------------------------------------------------------------------------------------------
# process-tree helpers (Linux /proc)
# ------------------------------------------------------------------------------------------
def _children_map() -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        out.setdefault(ppid, []).append(int(entry))
    return out


def _descendants(pid: int) -> list[int]:
    children, out, todo = _children_map(), [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _pgid(pid: int) -> int:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return 0


def _signal_groups(groups: set[int], sig: int) -> None:
    for g in groups:
        if g > 1 and g != os.getpgrp():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(g, sig)
