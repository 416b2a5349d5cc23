"""The Dagster UI, driven in Chromium the way a researcher meets it.

One ``dagster dev`` (own process group, temporary DAGSTER_HOME and data root) serves the
pipeline's Definitions plus a test-only code location with a plot asset. While it starts, one
batch is materialised into the same instance, so the UI shows runs, partitions and metadata.
Every step saves a screenshot under ``test-artifacts/ui/``.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import dagster as dg
import numpy as np
import pandas as pd
import pytest
from plot_location import PLOT_ASSET, PLOT_METADATA_KEY, keyframe_score_plot
from ui_site import REPO, Site, SiteSpec, needs_chromium

from h2r_pipeline import definitions
from h2r_pipeline.definitions import defs
from h2r_pipeline.defs.common import H2RPaths, H2RProfile, video_batches
from h2r_pipeline.storage.io_manager import ParquetIOManager

sync_api = pytest.importorskip("playwright.sync_api")

SHOTS = REPO / "test-artifacts" / "ui"
BATCH = "tiny"
#: how long a run launched from the UI may take (see test_materialising_one_partition_...)
RUN_CEILING_S = 480
PLOT_MODULE = "h2r_pipeline_tests.ui.plot_location"

pytestmark = needs_chromium


# --------------------------------------------------------------------------------------------
# the site: a data root with one materialised batch, and dagster dev serving it


def _write_tiny_batch(raw: Path) -> None:
    """Two real mp4 demonstrations (a square crossing a grey table) and their annotations."""
    folder = raw / BATCH
    folder.mkdir(parents=True)
    rows = []
    for i, (action, obj, command) in enumerate(
        [("pick", "red block", "pick red block up"), ("reach", "blue cup", "reach blue cup")]
    ):
        vid = f"{BATCH}_{i:04d}"
        writer = cv2.VideoWriter(str(folder / f"{vid}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                 12.0, (96, 72))
        for k in range(24):
            frame = np.full((72, 96, 3), 120, np.uint8)
            cv2.rectangle(frame, (5 + 3 * k, 24), (25 + 3 * k, 44), (40 + 80 * i, 200, 90), -1)
            writer.write(frame)
        writer.release()
        rows.append(dict(video_id=vid, file=f"{vid}.mp4", action=action, object=obj, target="",
                         command=command, split="test"))
    pd.DataFrame(rows).to_csv(folder / "annotations.csv", index=False)


def _prepare(home: Path, root: Path) -> dict[str, str]:
    """The batch's videos, and its partition in the UI's instance before the sensor could add
    it (and launch the whole per-batch job on its own)."""
    _write_tiny_batch(root / "raw")
    dg.DagsterInstance.from_config(str(home)).add_dynamic_partitions(video_batches.name, [BATCH])
    return {}


def _materialise_batch(home: Path, root: Path) -> None:
    """Ingest, clips and keyframes of the batch, and the plot asset, into the UI's instance
    (while the UI starts, 13-23 s)."""
    instance = dg.DagsterInstance.from_config(str(home))
    resources = {"io_manager": ParquetIOManager(root=str(root)), "paths": H2RPaths(root=str(root)),
                 "profile": H2RProfile(name="smoke")}
    prep = dg.load_assets_from_modules(definitions.BATCH_ASSET_MODULES)
    assert dg.materialize(prep, partition_key=BATCH, instance=instance,
                          resources=resources).success
    assert dg.materialize([keyframe_score_plot], instance=instance,
                          resources={"paths": H2RPaths(root=str(root))}).success


def _serves_every_asset(site: Site) -> bool:
    wanted = {k.to_user_string() for k in defs.resolve_asset_graph().get_all_asset_keys()}
    return wanted | {PLOT_ASSET} <= site.asset_keys()


SITE = SiteSpec(
    modules=("h2r_pipeline.definitions", PLOT_MODULE), shots=SHOTS, prepare=_prepare,
    while_starting=_materialise_batch, ready=_serves_every_asset, fresh_shots=True,
    viewport=(1920, 1200),
    # runs launched from the UI start at once (no queue for the daemon to poll)
    instance_yaml="telemetry:\n  enabled: false\nrun_coordinator:\n"
    "  module: dagster._core.run_coordinator\n  class: DefaultRunCoordinator\n",
)


def shot(pg, name: str) -> None:
    pg.screenshot(path=str(SHOTS / f"{name}.png"), full_page=True)


# --------------------------------------------------------------------------------------------
# the steps


def _drawn_labels(pg) -> list[str]:
    """Every line of text drawn inside the lineage graph's SVG nodes (asset and group boxes)."""
    texts = pg.locator("svg foreignObject").evaluate_all("els => els.map(e => (e.firstElementChild && e.firstElementChild.innerText) || '')")
    return [line.strip() for t in texts for line in t.splitlines() if line.strip()]


def _shown_as(name: str, label: str) -> bool:
    """A node label shows ``name`` in full or middle-truncated (``video2comma…_model``)."""
    if label == name:
        return True
    head, sep, tail = label.partition("…")
    return bool(sep) and len(head) + len(tail) < len(name) and name.startswith(head) \
        and name.endswith(tail)


def _wait_for_labels(pg, wanted: list[str]) -> list[str]:
    """The graph's labels once every wanted name is drawn (the layout settles over a few
    frames), or the last labels seen after about 15 s."""
    labels: list[str] = []
    for _ in range(30):
        labels = _drawn_labels(pg)
        if all(any(_shown_as(n, lab) for lab in labels) for n in wanted):
            break
        pg.wait_for_timeout(500)
    return labels


def test_asset_graph_draws_every_group_and_every_asset(site, page):

    graph = defs.resolve_asset_graph()
    by_group: dict[str, list[str]] = {}
    for key in graph.get_all_asset_keys():
        by_group.setdefault(graph.get(key).group_name, []).append(key.to_user_string())
    groups = sorted(by_group)

    # the global lineage opens with one folded box per group
    page.goto(f"{site.url}/asset-groups")
    labels = _wait_for_labels(page, groups)
    shot(page, "01_asset_graph_groups")
    assert set(groups) <= set(labels), f"group boxes missing from the lineage graph: {labels}"
    # unfold them all from the graph's context menu (the picture a user sees of the chain)
    expand = page.get_by_role("menuitem", name="Expand all groups")
    for attempt in range(3):  # a pop-up arriving meanwhile closes the menu: open it again
        page.mouse.click(1800, 1100, button="right")
        try:
            expand.click(timeout=10_000)
            break
        except sync_api.TimeoutError:
            if attempt == 2:
                raise
    _wait_for_labels(page, by_group[groups[0]])
    shot(page, "02_asset_graph_expanded")

    # the whole graph no longer fits one screen, and nodes off screen are not drawn: check
    # every asset on its group's own lineage page
    location = site.location_of(by_group[groups[0]][0])
    for i, group in enumerate(groups):
        page.goto(f"{site.url}/locations/{location}/asset-groups/{group}/lineage")
        labels = _wait_for_labels(page, by_group[group])
        shot(page, f"02_{i + 1}_group_{group}")
        missing = [n for n in by_group[group] if not any(_shown_as(n, lab) for lab in labels)]
        assert not missing, f"group {group}: assets not drawn: {missing}; labels: {labels}"


def test_partitioned_asset_lists_the_batch_partition(site, page):
    page.goto(f"{site.url}/assets/keyframes?view=partitions")
    sync_api.expect(page.get_by_text("Materialized (1)")).to_be_visible()
    sync_api.expect(page.get_by_text(BATCH, exact=True).first).to_be_visible()
    shot(page, "03_keyframes_partitions")


LATEST_METADATA = """
query($key: AssetKeyInput!) { assetOrError(assetKey: $key) { ... on Asset {
    assetMaterializations(limit: 1) { partition metadataEntries { label } }
} } }
"""


def test_materialised_batch_assets_show_row_counts_previews_and_paths(site, page):
    names = sorted(k.to_user_string() for a in dg.load_assets_from_modules(
        definitions.BATCH_ASSET_MODULES) for k in a.keys)
    for name in names:
        data = site.graphql(LATEST_METADATA, {"key": {"path": [name]}})
        (latest,) = data["assetOrError"]["assetMaterializations"]
        labels = {e["label"] for e in latest["metadataEntries"]}
        assert latest["partition"] == BATCH
        assert {"dagster/row_count", "preview", "path"} <= labels, f"{name}: {sorted(labels)}"
    page.goto(f"{site.url}/assets/raw_videos?partition={BATCH}")
    sync_api.expect(page.get_by_text("preview", exact=True).first).to_be_visible()
    shot(page, "03b_raw_videos_metadata")


RUNS = """
{ runsOrError { ... on Runs { results {
    runId status tags { key value } assetSelection { path }
} } } }
"""
RUN_ERRORS = """
query($id: ID!) { logsForRun(runId: $id) { ... on EventConnection { events {
    ... on ExecutionStepFailureEvent { error { message } }
    ... on RunFailureEvent { error { message } }
} } } }
"""


def _ui_runs(site: Site) -> list[dict]:
    runs = site.graphql(RUNS)["runsOrError"]["results"]
    return [r for r in runs if {"key": "dagster/from_ui", "value": "true"} in r["tags"]]


def test_materialising_one_partition_from_the_ui_succeeds(site, page):
    before = {r["runId"] for r in _ui_runs(site)}
    page.goto(f"{site.url}/assets/keyframes?view=partitions")
    page.get_by_role("button", name="Materialize…").click()
    dialog = page.get_by_role("dialog")
    dialog.get_by_role("button", name="All", exact=True).click()
    sync_api.expect(dialog.get_by_text("1 partition", exact=True)).to_be_visible()
    shot(page, "04_materialize_partition_dialog")
    dialog.get_by_role("button", name="Launch 1 run").click()

    # the run process imports the whole code location first: on a loaded 2-core machine that
    # alone took over 180 s, so the ceiling is generous (a run that hangs still fails)
    run, deadline = None, time.time() + RUN_CEILING_S
    while time.time() < deadline:
        new = [r for r in _ui_runs(site) if r["runId"] not in before]
        if new and new[0]["status"] in ("SUCCESS", "FAILURE", "CANCELED"):
            run = new[0]
            break
        time.sleep(1.0)
    assert run is not None, f"the run launched from the UI did not finish within {RUN_CEILING_S} s"
    assert {"key": "dagster/partition", "value": BATCH} in run["tags"]
    assert run["assetSelection"] == [{"path": ["keyframes"]}]
    if run["status"] != "SUCCESS":
        events = site.graphql(RUN_ERRORS, {"id": run["runId"]})["logsForRun"]["events"]
        errors = [e["error"]["message"][:2000] for e in events if e.get("error")]
        raise AssertionError(f"run {run['runId']} ended {run['status']}: {errors}")
    page.goto(f"{site.url}/runs/{run['runId']}")
    sync_api.expect(page.get_by_text("Success").first).to_be_visible()
    sync_api.expect(page.get_by_text("Loading run logs…")).to_have_count(0)
    shot(page, "05_run_succeeded")


def test_plot_in_asset_metadata_is_shown_as_an_image(site, page):

    page.goto(f"{site.url}/assets/{PLOT_ASSET}")
    row = page.get_by_role("row").filter(has=page.get_by_text(PLOT_METADATA_KEY, exact=True))
    row.get_by_text("[Show Markdown]").click()
    image = page.get_by_role("dialog").locator("img[src^='data:image/png']")
    sync_api.expect(image).to_be_visible()
    width, height = image.evaluate("img => [img.naturalWidth, img.naturalHeight]")
    assert width > 100 and height > 100, (width, height)  # a decoded plot, not a broken icon
    shot(page, "06_plot_metadata_image")


ADD_PARTITION = """
mutation($repo: RepositorySelector!, $name: String!, $key: String!) {
  addDynamicPartition(repositorySelector: $repo, partitionsDefName: $name, partitionKey: $key) {
    __typename ... on PythonError { message } ... on UnauthorizedError { message }
} }
"""
LAUNCH_RUN = """
mutation($params: ExecutionParams!) { launchRun(executionParams: $params) {
    __typename ... on LaunchRunSuccess { run { runId } } ... on PythonError { message }
} }
"""
RUN_STATUS = "query($id: ID!) { runOrError(runId: $id) { ... on Run { status } } }"
STEP_ERRORS = """
query($id: ID!) { logsForRun(runId: $id) { ... on EventConnection { events {
    ... on ExecutionStepFailureEvent { error { message causes { message } } }
} } } }
"""


def test_a_partition_added_with_an_unsafe_name_from_the_ui_is_refused_at_its_first_step(site):
    """The add-partition dialog sends ``addDynamicPartition``; a run of the new partition then
    fails at ingest with the name rule, and nothing is read or written outside the data root."""
    bad = "../../escape"
    repo = {"repositoryLocationName": site.location_of("raw_videos"),
            "repositoryName": "__repository__"}
    added = site.graphql(ADD_PARTITION, {"repo": repo, "name": video_batches.name, "key": bad})
    assert added["addDynamicPartition"]["__typename"] == "AddDynamicPartitionSuccess", added
    params = {"selector": {**repo, "jobName": "video_prep_job"},
              "executionMetadata": {"tags": [{"key": "dagster/partition", "value": bad}]}}
    launched = site.graphql(LAUNCH_RUN, {"params": params})["launchRun"]
    assert launched["__typename"] == "LaunchRunSuccess", launched
    run_id = launched["run"]["runId"]
    status, deadline = None, time.time() + RUN_CEILING_S
    while time.time() < deadline:
        status = site.graphql(RUN_STATUS, {"id": run_id})["runOrError"].get("status")
        if status in ("SUCCESS", "FAILURE", "CANCELED"):
            break
        time.sleep(1.0)
    assert status == "FAILURE", status
    events = site.graphql(STEP_ERRORS, {"id": run_id})["logsForRun"]["events"]
    text = " ".join(c["message"] for e in events if e.get("error")
                    for c in [e["error"], *e["error"]["causes"]])
    assert "batch name '../../escape' refused" in text, text[:2000]
    outside = site.root.parent  # where ../../escape leads from data/raw/
    assert not (outside / "escape").exists() and not (outside / "escape.parquet").exists()
    assert not list((site.root / "warehouse").glob("*/*escape*"))
