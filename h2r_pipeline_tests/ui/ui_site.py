"""What the browser tests share: where Chromium is, a running ``dagster dev`` and how a test
module describes the site it needs (:class:`SiteSpec`; the fixtures are in conftest.py)."""

from __future__ import annotations

import json
import socket
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]
#: a browser test module's ``pytestmark``
needs_chromium = pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is not "
                                    "installed (make sysdeps installs Debian's chromium)")
TELEMETRY_OFF = "telemetry:\n  enabled: false\n"


@dataclass(frozen=True)
class SiteSpec:
    """The ``dagster dev`` a browser test module needs (its module-level ``SITE``)."""

    #: ``dagster dev -m`` modules served
    modules: tuple[str, ...]
    #: screenshot folder (the dagster dev log goes there too)
    shots: Path
    #: called with (DAGSTER_HOME, data root) before dagster dev starts; returns run ids by job
    prepare: Callable[[Path, Path], dict[str, str]]
    #: True once the site serves what the tests need
    ready: Callable[[Site], bool]
    #: called with (DAGSTER_HOME, data root) while dagster dev starts
    while_starting: Callable[[Path, Path], None] | None = None
    instance_yaml: str = TELEMETRY_OFF
    #: empty the screenshot folder first
    fresh_shots: bool = False
    viewport: tuple[int, int] = (1600, 1100)
    #: how long ``expect`` assertions wait
    expect_timeout_ms: int = 60_000


@dataclass
class Site:
    """A running ``dagster dev`` and how to talk to it."""

    url: str
    root: Path
    log: Path
    #: run ids of the jobs the spec's ``prepare`` ran, by job name
    runs: dict[str, str] = field(default_factory=dict)

    def graphql(self, query: str, variables: dict | None = None) -> dict:
        body = json.dumps({"query": query, "variables": variables or {}}).encode()
        req = urllib.request.Request(f"{self.url}/graphql", data=body,
                                     headers={"Content-Type": "application/json"})
        out = json.loads(urllib.request.urlopen(req, timeout=180).read())
        if out.get("errors"):
            raise AssertionError(f"GraphQL errors: {out['errors']}")
        return out["data"]

    def location_of(self, asset: str) -> str:
        """The code location that serves ``asset``."""
        nodes = self.graphql("{ assetNodes { assetKey { path } repository { location { name } } } }")
        for n in nodes["assetNodes"]:
            if "/".join(n["assetKey"]["path"]) == asset:
                return n["repository"]["location"]["name"]
        raise AssertionError(f"no code location serves {asset}")

    def asset_keys(self) -> set[str]:
        nodes = self.graphql("{ assetNodes { assetKey { path } } }")["assetNodes"]
        return {"/".join(n["assetKey"]["path"]) for n in nodes}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
