"""The browser tests' fixtures: one ``dagster dev`` per test module, described by the module's
``SITE`` (a :class:`ui_site.SiteSpec`), and one Chromium page on it."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ui_site import CHROMIUM, CHROMIUM_ARGS, REPO, Site, SiteSpec, free_port

#: how long dagster dev may take to serve the site
START_TIMEOUT_S = 240


def _environment(root: Path) -> dict[str, str]:
    """What the runs and dagster dev read: the data root and the smoke profile."""
    return {"H2R_DATA_ROOT": str(root), "H2R_PROFILE": "smoke"}


def _prepared(spec: SiteSpec, home: Path, root: Path) -> dict[str, str]:
    """``spec.prepare`` with the site's environment set in this process meanwhile."""
    env = _environment(root)
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        return spec.prepare(home, root)
    finally:
        for k, v in old.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)


@pytest.fixture(scope="module")
def site(request, tmp_path_factory):
    """``dagster dev`` (own process group, temporary DAGSTER_HOME and data root) serving the
    test module's ``SITE``, after its ``prepare`` ran; killed after the module's tests."""
    spec: SiteSpec = request.module.SITE
    base = tmp_path_factory.mktemp("ui")
    home, root = base / "dagster_home", base / "data"
    home.mkdir()
    (home / "dagster.yaml").write_text(spec.instance_yaml)
    if spec.fresh_shots and spec.shots.exists():
        shutil.rmtree(spec.shots)
    spec.shots.mkdir(parents=True, exist_ok=True)
    runs = _prepared(spec, home, root)
    env = {**os.environ, **_environment(root), "DAGSTER_HOME": str(home),
           "DAGSTER_DISABLE_TELEMETRY": "1"}
    log = spec.shots / "dagster_dev.log"
    command = [str(Path(sys.executable).parent / "dagster"), "dev",
               *(arg for m in spec.modules for arg in ("-m", m))]
    port = free_port()
    with open(log, "wb") as fh:
        # its own process group: `dagster dev` in the background ignores SIGINT/SIGTERM
        proc = subprocess.Popen([*command, "-h", "127.0.0.1", "-p", str(port)], cwd=REPO,
                                env=env, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)
    s = Site(f"http://127.0.0.1:{port}", root, log, runs)
    try:
        if spec.while_starting is not None:
            spec.while_starting(home, root)
        _wait_until_ready(s, spec, proc)
        yield s
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)


def _wait_until_ready(s: Site, spec: SiteSpec, proc: subprocess.Popen) -> None:
    deadline = time.time() + START_TIMEOUT_S
    while time.time() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"dagster dev exited with {proc.returncode}; see {s.log}")
        try:
            if spec.ready(s):
                return
        except (OSError, AssertionError, ValueError):
            pass
        time.sleep(1.0)
    raise AssertionError(f"dagster dev did not serve the site in {START_TIMEOUT_S} s; "
                         f"see {s.log}")


@pytest.fixture(scope="module")
def page(request, site):
    """A Chromium page on the site, the first-run pop-up of a fresh instance skipped."""
    sync_api = pytest.importorskip("playwright.sync_api")
    spec: SiteSpec = request.module.SITE
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        width, height = spec.viewport
        pg = browser.new_page(viewport={"width": width, "height": height})
        pg.set_default_timeout(60_000)
        # assertions wait as long as asked (the 5 s default failed on a loaded machine)
        sync_api.expect.set_options(timeout=spec.expect_timeout_ms)
        # skip the pop-up when it comes on the first page, and whenever it shows up again
        popup = pg.get_by_text("Join the Dagster community")
        pg.goto(f"{site.url}/overview")
        try:
            popup.wait_for(timeout=15_000)
            pg.screenshot(path=str(spec.shots / "00_first_run_popup.png"), full_page=True)
            pg.get_by_role("button", name="Skip").click()
        except sync_api.TimeoutError:
            pass
        pg.add_locator_handler(popup, lambda _: pg.get_by_role("button", name="Skip").click())
        try:
            yield pg
        finally:
            browser.close()
