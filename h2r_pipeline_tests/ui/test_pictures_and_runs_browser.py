"""What a researcher came to see, in Chromium: per-video pictures, inline plots and rounded
tables, runs that belong to the code location (job pages, re-execution), schedules that are on,
kinds and checks.

One ``dagster dev`` (own process group, temporary DAGSTER_HOME and data root) serves the
pipeline. Before it starts, one small synthetic batch goes through the whole chain with runs
launched the way ``make demo`` launches them (``run_launch.CodeLocationRuns``), in the smoke
profile. Screenshots go to ``test-artifacts/ui/pictures/``.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import dagster as dg
import pandas as pd
import pytest
from ui_site import REPO, Site, SiteSpec, needs_chromium

from h2r_pipeline.defs.common import video_batches
from h2r_pipeline.vocabulary import PRIMITIVES

sync_api = pytest.importorskip("playwright.sync_api")

SHOTS = REPO / "test-artifacts" / "ui" / "pictures"
BATCH = "pics"
LOCATION = "h2r_pipeline.definitions"
#: videos of the batch (the ends of their ids and files) whose labelled command is removed
UNLABELLED = ("_0004.mp4", "_0005.mp4")
#: the window width the pictures must fit at (a laptop's)
NARROW = 1280

pytestmark = needs_chromium


def _run_chain(home: Path, root: Path) -> dict[str, str]:
    """Render a 6-video batch and run the demo's jobs on it; the run id of each job.

    No policy is trained: TD3 reuses the committed policies and no baseline exists, which
    ``policy_evaluation``'s checks report."""
    from h2r_pipeline.run_launch import CodeLocationRuns
    from h2r_pipeline.synthetic import SynthConfig, generate_batch

    generate_batch(root / "raw" / BATCH, SynthConfig(
        n_videos=6, seed=3, size=(160, 120), fps=10, test_fraction=0.5,
        actions=("reach", "pick", "put_into")))
    # two videos without a labelled command: their outcomes can only be "unverified"
    labels = pd.read_csv(root / "raw" / BATCH / "annotations.csv", keep_default_na=False)
    # (ingest renders a command from action, object and target: those go too, but the action)
    labels.loc[labels["file"].str.endswith(UNLABELLED), ["object", "target", "command"]] = ""
    labels.to_csv(root / "raw" / BATCH / "annotations.csv", index=False)
    instance = dg.DagsterInstance.from_config(str(home))
    instance.add_dynamic_partitions(video_batches.name, [BATCH])
    train = {"config": {"train_batches": [BATCH], "reuse_committed": False}}
    steps = [
        ("video_prep_job", BATCH, None),
        ("models_job", None, {"ops": {m: train for m in (
            "tsm_model", "object_namer_model", "video2command_model")}}),
        # the TD3 policies committed in data/policies/ (reused, not trained)
        *(("td3_policies_job", a, None) for a in PRIMITIVES),
        ("video_batch_job", BATCH, None),
        ("reevaluation_job", None, {"ops": {"policy_evaluation": {"config": {
            "episodes": 2, "n_objects": 4}}}}),
    ]
    runs = {}
    with CodeLocationRuns(instance) as location:
        for job, partition, cfg in steps:
            res = location.run(job, partition=partition, run_config=cfg)
            assert res.success, f"{job} [{partition}] failed: {res.errors}"
            runs[job] = res.run_id
    return runs


def _serves_assets(site: Site) -> bool:
    """The code location is loaded (before that the UI shows the instance's materialised
    assets as external ones, with nothing to launch) and serves assets."""
    entries = site.graphql("""{ workspaceOrError { ... on Workspace { locationEntries {
        name loadStatus } } } }""")["workspaceOrError"]["locationEntries"]
    loaded = bool(entries) and all(e["loadStatus"] == "LOADED" for e in entries)
    return loaded and bool(site.graphql("{ assetNodes { id } }")["assetNodes"])


# generous waits on conditions: on a loaded machine a page with pictures took over 30 s
SITE = SiteSpec(modules=(LOCATION,), shots=SHOTS, prepare=_run_chain, ready=_serves_assets,
                viewport=(1600, 1100), expect_timeout_ms=120_000)


def shot(pg, name: str, at=None) -> None:
    """A screenshot of the window, scrolled to ``at`` (a locator) when given: the asset pages
    scroll inside a panel, so a full-page shot would show only their top."""
    if at is not None:
        at.scroll_into_view_if_needed()
    pg.screenshot(path=str(SHOTS / f"{name}.png"))


def _metadata(pg):
    return pg.get_by_role("heading", name="Metadata").or_(
        pg.get_by_text("Metadata", exact=True)).first


def _inline_pictures(pg, minimum: int) -> list[tuple[int, int]]:
    """Sizes of the decoded pictures shown on the page without opening anything."""
    images = pg.locator("img[src*='/logs/h2r_pictures/']")
    sync_api.expect(images.nth(minimum - 1)).to_be_visible()
    pg.wait_for_function(
        "n => [...document.querySelectorAll(\"img[src*='/logs/h2r_pictures/']\")]"
        ".slice(0, n).every(i => i.complete && i.naturalWidth > 0)", arg=minimum)
    return images.evaluate_all("els => els.map(i => [i.naturalWidth, i.naturalHeight])")


def test_each_video_has_its_page_of_pictures(site, page):
    page.goto(f"{site.url}/assets/video_pages?partition={BATCH}")
    sync_api.expect(page.get_by_text(re.compile(r"^video 01$")).first).to_be_visible()
    # six videos: a contact sheet each, crops where objects were selected, two rollouts
    sizes = _inline_pictures(page, 6)
    images = page.locator("img[src*='/logs/h2r_pictures/']")
    shot(page, "10_video_pages", images.first)
    shot(page, "10b_video_pages_rollout", images.nth(2))
    assert all(w > 100 and h > 40 for w, h in sizes), sizes
    assert page.get_by_text("[Show Markdown]").count() == 0


def test_rollouts_show_as_filmstrips_beside_counted_outcomes(site, page):
    page.goto(f"{site.url}/assets/command_execution?partition={BATCH}")
    sync_api.expect(page.get_by_text("outcome_bars", exact=True).first).to_be_visible()
    entries = site.graphql(EXECUTED, {"p": BATCH})["assetNodeOrError"][
        "latestMaterializationByPartition"][0]["metadataEntries"]
    executed = int(next(e["text"] for e in entries if e.get("label") == "executed").split("/")[0])
    sizes = _inline_pictures(page, executed + 1)
    shot(page, "11_command_execution", page.locator("img[src*='/logs/h2r_pictures/']").first)
    # a filmstrip for every executed command, and the outcome bars
    assert len(sizes) >= executed + 1, sizes


def test_confusion_matrices_and_tables_are_inline_and_rounded(site, page):
    page.goto(f"{site.url}/assets/action_accuracy")
    _inline_pictures(page, 1)
    shot(page, "12_action_accuracy", page.locator("img[src*='/logs/h2r_pictures/']").first)
    page.goto(f"{site.url}/assets/command_bleu")
    sync_api.expect(page.get_by_text("bleu4", exact=True).first).to_be_visible()
    shot(page, "13_command_bleu", _metadata(page))
    table = page.locator("table").filter(has=page.get_by_text("bleu4", exact=True)).last
    cells = table.locator("td").all_inner_texts()
    numbers = [c for c in cells if c.replace(".", "", 1).isdigit()]
    assert numbers, cells
    assert not [c for c in cells if "e-" in c], cells
    assert all(len(c.partition(".")[2]) <= 3 for c in numbers), numbers


def test_demo_runs_are_listed_on_their_job_page(site, page):
    page.goto(f"{site.url}/locations/{LOCATION}/jobs/video_batch_job/runs")
    sync_api.expect(page.get_by_text(site.runs["video_batch_job"][:8]).first).to_be_visible()
    shot(page, "14_job_runs")
    assert page.get_by_text("No runs found").count() == 0


EXECUTED = """query($p: String!) { assetNodeOrError(assetKey: {path: ["command_execution"]}) {
    ... on AssetNode { latestMaterializationByPartition(partitions: [$p]) { metadataEntries {
    ... on TextMetadataEntry { label text } } } } } }"""
OUTCOME = re.compile(r"command matched|command wrong \(action (matched|wrong), object "
                     r"(matched|wrong)\)|unverified \(no ground truth\)")


def test_outcomes_are_told_against_the_ground_truth(site, page):
    for asset in ("command_execution", "video_pages"):
        page.goto(f"{site.url}/assets/{asset}?partition={BATCH}")
        headline = page.get_by_text("label_match", exact=True).first
        sync_api.expect(headline).to_be_visible()
        sync_api.expect(page.get_by_text("executed", exact=True).first).to_be_visible()
        # four of six videos are labelled: k/4 of them match
        sync_api.expect(page.get_by_text(re.compile(r"^\d/4 \(\d+%\)$")).first).to_be_visible()
        shot(page, f"19_{asset}_headline", headline)
    # every page names its outcome against the label; the unlabelled ones are unverified
    for i in range(6):
        entry = page.get_by_text(re.compile(rf"^video {i + 1:02d}$")).first
        sync_api.expect(entry).to_be_visible()
        text = page.locator("tr").filter(has=entry).first.inner_text()
        assert OUTCOME.search(text), text
        # entries follow the video ids: the i-th is video ..._000i
        assert ("unverified" in text) == (f"_{i:04d}.mp4" in UNLABELLED), text


def _pictures_wider_than_their_cells(pg) -> list[dict]:
    """Each inline picture cut off: reaching past the part of its cell the metadata panel shows
    (the panel scrolls sideways, so what lies beyond its right edge is hidden), or drawn smaller
    than it is."""
    return pg.locator("img[src*='/logs/h2r_pictures/']").evaluate_all("""els => els.map(img => {
        let panel = img.parentElement;
        while (panel && getComputedStyle(panel).overflowX === 'visible')
            panel = panel.parentElement;
        panel = panel || document.body;
        panel.scrollLeft = 0;  // as the page opens: not scrolled sideways to the picture
        const i = img.getBoundingClientRect(), p = panel.getBoundingClientRect();
        const td = img.closest('td');
        const cell = td ? td.getBoundingClientRect().right : p.right;
        return {src: img.src.split('/').slice(-2)[0], right: Math.round(i.right),
                shown: Math.round(i.width), natural: img.naturalWidth,
                visible_right: Math.round(Math.min(cell, p.left + panel.clientWidth))};
    }).filter(p => p.right > p.visible_right + 1 || p.shown < p.natural - 1)""")


@pytest.mark.parametrize("width", [NARROW, 1920])
def test_no_picture_is_wider_than_its_cell(site, page, width):
    page.set_viewport_size({"width": width, "height": 1000})
    try:
        for asset, n in (("video_pages", 6), ("command_execution", 2), ("object_names", 1),
                         ("action_accuracy", 1), ("policy_evaluation", 1)):
            part = f"?partition={BATCH}" if asset in ("video_pages", "command_execution",
                                                      "object_names") else ""
            page.goto(f"{site.url}/assets/{asset}{part}")
            _inline_pictures(page, n)
            shot(page, f"20_{asset}_{width}", page.locator(
                "img[src*='/logs/h2r_pictures/']").first)
            too_wide = _pictures_wider_than_their_cells(page)
            assert not too_wide, f"{asset} at {width} px: {too_wide}"
            # each picture links to its full-size PNG
            links = page.locator("a:has(img[src*='/logs/h2r_pictures/'])")
            assert links.count() == page.locator("img[src*='/logs/h2r_pictures/']").count()
    finally:
        page.set_viewport_size({"width": SITE.viewport[0], "height": SITE.viewport[1]})


def test_every_column_has_a_description(site, page):
    from h2r_pipeline.storage.column_docs import column_description

    undescribed = {}
    for table in sorted((site.root / "warehouse").glob("*/*.parquet")):
        asset = table.parent.name
        columns = pd.read_parquet(table).columns
        missing = [c for c in columns if not column_description(str(c), asset)]
        if missing:
            undescribed[asset] = missing
    assert not undescribed, undescribed
    page.goto(f"{site.url}/assets/command_execution?partition={BATCH}")
    sync_api.expect(page.get_by_text("verdict", exact=True).first).to_be_visible()
    # the UI renders the description as markdown: look for its plain first clause
    described = page.get_by_text(column_description("verdict", "command_execution")
                                 .split(";")[0])
    sync_api.expect(described.first).to_be_visible()
    shot(page, "21_column_descriptions", described.first)


PARENT = """query($id: ID!) { runOrError(runId: $id) { ... on Run { status parentRunId } } }"""
CHILDREN = """query($root: String!) { runsOrError(filter: {tags: [{key: "dagster/root_run_id",
value: $root}]}) { ... on Runs { results { runId status parentRunId } } } }"""


def test_a_demo_run_is_re_executed_from_the_ui(site, page):
    parent = site.runs["video_prep_job"]
    page.goto(f"{site.url}/runs/{parent}")
    sync_api.expect(page.get_by_text("Success").first).to_be_visible()
    page.get_by_role("button", name="Re-execute all").first.click()
    child, deadline = None, time.time() + 180
    while time.time() < deadline:
        runs = site.graphql(CHILDREN, {"root": parent})["runsOrError"]["results"]
        done = [r for r in runs if r["parentRunId"] == parent
                and r["status"] in ("SUCCESS", "FAILURE", "CANCELED")]
        if done:
            child = done[0]
            break
        time.sleep(1.0)
    shot(page, "15_reexecuted_run")
    assert child is not None, "the re-execution did not finish within 180 s"
    assert child["status"] == "SUCCESS", child


def test_kinds_owners_and_checks_are_on_the_asset_pages(site, page):
    page.goto(f"{site.url}/assets/tsm_model")
    sync_api.expect(page.get_by_text("pytorch").first).to_be_visible()
    sync_api.expect(page.get_by_text("video-understanding").first).to_be_visible()
    shot(page, "16_tsm_model_overview")
    # policy_evaluation lacks every baseline: a warning check, not a silently fresh table
    page.goto(f"{site.url}/assets/policy_evaluation?view=checks")
    sync_api.expect(page.get_by_text("every_policy_evaluated").first).to_be_visible()
    shot(page, "17_policy_evaluation_checks")
    page.goto(f"{site.url}/assets/policy_evaluation")
    _inline_pictures(page, 1)
    shot(page, "17b_policy_evaluation", page.locator("img[src*='/logs/h2r_pictures/']").first)
    checks = site.graphql("""{ assetNodeOrError(assetKey: {path: ["policy_evaluation"]}) {
        ... on AssetNode { assetChecksOrError { ... on AssetChecks { checks { name
        executionForLatestMaterialization { evaluation { success severity } } } } } } } }""")
    by_name = {c["name"]: c["executionForLatestMaterialization"]["evaluation"]
               for c in checks["assetNodeOrError"]["assetChecksOrError"]["checks"]}
    assert by_name["every_policy_evaluated"] == {"success": False, "severity": "WARN"}


def test_schedules_are_running_by_default(site, page):
    data = site.graphql("""{ schedulesOrError(repositorySelector: {repositoryName:
        "__repository__", repositoryLocationName: "h2r_pipeline.definitions"}) {
        ... on Schedules { results { name scheduleState { status } } } } }""")
    states = {s["name"]: s["scheduleState"]["status"]
              for s in data["schedulesOrError"]["results"]}
    assert states == {"nightly_reevaluation": "RUNNING", "nightly_batch_rescoring": "RUNNING"}
    sensors = site.graphql("""{ sensorsOrError(repositorySelector: {repositoryName:
        "__repository__", repositoryLocationName: "h2r_pipeline.definitions"}) {
        ... on Sensors { results { name sensorState { status } } } } }""")
    # the automation conditions of action_accuracy and command_bleu are evaluated by it
    assert {s["name"]: s["sensorState"]["status"] for s in sensors["sensorsOrError"]["results"]
            }["evaluation_automation_sensor"] == "RUNNING"
    page.goto(f"{site.url}/automation")
    sync_api.expect(page.get_by_text("nightly_reevaluation").first).to_be_visible()
    # the four toggles (two sensors, two schedules) load switched on
    page.wait_for_function("() => document.querySelectorAll(\"input[type='checkbox']:checked\")"
                           ".length >= 4", timeout=30_000)
    shot(page, "18_automation")
