"""``make ui``'s ``dagster dev`` stops on a signal to its process group, even when started in
the background with SIGINT ignored (as a non-interactive shell starts it)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request

from h2r_pipeline.dev_server import dagster_dev_argv
from h2r_pipeline_tests.ui.ui_site import REPO, TELEMETRY_OFF, free_port

#: generous: dagster dev loads the definitions before it serves
SERVE_TIMEOUT_S = 300
STOP_TIMEOUT_S = 120


def _ignore_int() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _serving(url: str) -> bool:
    try:
        return urllib.request.urlopen(f"{url}/server_info", timeout=5).status == 200
    except OSError:
        return False


def _group_alive(pgid: int, proc: subprocess.Popen) -> bool:
    """Whether a process of the group is left (the leader reaped first: a zombie counts)."""
    proc.poll()
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_sigterm_to_the_process_group_stops_dagster_dev_and_its_children(tmp_path):
    (tmp_path / "dagster.yaml").write_text(TELEMETRY_OFF)
    port = free_port()
    env = {**os.environ, "DAGSTER_HOME": str(tmp_path), "H2R_DATA_ROOT": str(tmp_path / "data")}
    with open(tmp_path / "dev.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "h2r_pipeline.dev_server", str(port)],
                                cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, preexec_fn=_ignore_int)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + SERVE_TIMEOUT_S
        while time.time() < deadline and proc.poll() is None and not _serving(url):
            time.sleep(1.0)
        assert _serving(url), (tmp_path / "dev.log").read_text()[-3000:]
        os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.time() + STOP_TIMEOUT_S
        while time.time() < deadline and _group_alive(proc.pid, proc):
            time.sleep(0.5)
        assert not _group_alive(proc.pid, proc), "dagster dev's process group outlived SIGTERM"
    finally:
        if _group_alive(proc.pid, proc):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


def test_the_command_is_this_environments_dagster_dev():
    argv = dagster_dev_argv(3130)
    assert argv[0].endswith("dagster") and argv[1:3] == ["dev", "-m"]
    assert argv[-2:] == ["-p", "3130"]
