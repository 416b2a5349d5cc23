"""The whole video-understanding chain on tiny synthetic batches, through the real jobs."""

import dagster as dg
import pytest

from h2r_pipeline.defs.common import video_batches
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.synthetic import SynthConfig, generate_batch


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    import os

    root = tmp_path_factory.mktemp("chain") / "data"
    generate_batch(root / "raw" / "tr", SynthConfig(n_videos=10, seed=1, size=(160, 120), fps=10,
                                                    test_fraction=0.0))
    generate_batch(root / "raw" / "ev", SynthConfig(n_videos=4, seed=2, size=(160, 120), fps=10,
                                                    test_fraction=1.0))
    old = {k: os.environ.get(k) for k in ("H2R_DATA_ROOT", "H2R_PROFILE")}
    os.environ.update(H2R_DATA_ROOT=str(root), H2R_PROFILE="smoke")
    try:
        from h2r_pipeline.definitions import defs

        instance = dg.DagsterInstance.ephemeral()
        instance.add_dynamic_partitions(video_batches.name, ["tr", "ev"])
        train_cfg = {"config": {"train_batches": ["tr"], "reuse_committed": False}}
        steps = [
            ("video_prep_job", "tr", None),
            ("video_prep_job", "ev", None),
            # the TSM sees the central 80% of each frame (an asset option users set in the UI)
            ("models_job", None, {"ops": {"tsm_model": {"config": {**train_cfg["config"],
                                                                   "roi": 0.8}},
                                          "object_namer_model": train_cfg,
                                          "video2command_model": train_cfg}}),
            ("video_batch_job", "ev", None),
            ("video_evaluation_job", None, None),
        ]
        results = {}
        for job, part, cfg in steps:
            res = defs.resolve_job_def(job).execute_in_process(
                instance=instance, partition_key=part, run_config=cfg, raise_on_error=False)
            results[(job, part)] = res
            assert res.success, f"{job} [{part}] failed"
        yield root, results
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_every_video_gets_a_command_of_its_own_action_and_objects_or_none_with_a_reason(chain):
    import json

    from h2r_pipeline.vocabulary import parse_command

    root, _ = chain
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    cmds = cat.query("SELECT * FROM commands WHERE partition = 'ev'")
    names = cat.query("SELECT * FROM object_names WHERE partition = 'ev'")
    labels = cat.query("SELECT * FROM action_labels WHERE partition = 'ev'").set_index("video_id")
    assert len(cmds) == 4
    for r in cmds.itertuples():
        if r.command == "none":
            assert r.reason
            continue
        parsed = parse_command(r.command)
        # fusion picks among this video's TSM top-5 actions and its namer candidates
        assert parsed.action in list(labels.loc[r.video_id, "top_actions"])
        cands = {role: [p for p, _ in json.loads(c)] for role, c in
                 names[names["video_id"] == r.video_id][["role", "candidates"]].values}
        assert parsed.object in cands.get("pickable", [])
        if parsed.target:
            assert parsed.target in cands.get("placeable", [])


def test_action_labels_have_top5_and_a_primitive(chain):
    root, _ = chain
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    labels = cat.query("SELECT * FROM action_labels")
    assert len(labels) == 4
    assert set(labels["primitive"]) <= {"reach", "pick", "move", "put", "none"}
    assert all(len(t) == 5 for t in labels["top_actions"])


def test_bleu_table_has_every_method_and_both_styles(chain):
    root, _ = chain
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    bleu = cat.query("SELECT * FROM command_bleu")
    assert set(bleu["method"]) == {"ours", "ours w/o key frame", "ours w/o object sel.",
                                   "video2command"}
    assert set(bleu["style"]) == {"sentence", "corpus"}
    assert bleu[["bleu1", "bleu2", "bleu3", "bleu4"]].apply(lambda c: c.between(0, 1)).all().all()
    acc = cat.query("SELECT * FROM action_accuracy")
    assert acc["test_set"].tolist() == ["test set 1"] and acc["clips"].tolist() == [4]


def test_model_cards_point_at_existing_checkpoints(chain):
    root, _ = chain
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    for view in ("tsm_model", "object_namer_model", "video2command_model"):
        card = cat.query(f"SELECT checkpoint, source FROM {view}")
        assert card["source"].tolist() == ["trained"]
        from pathlib import Path

        assert Path(card["checkpoint"][0]).is_file()
    # TSM validates on clips held out of the train split, never on a test split
    tsm = cat.query("SELECT checkpoint, train_clips, val_clips FROM tsm_model")
    assert int(tsm["train_clips"][0]) + int(tsm["val_clips"][0]) == 10
    from h2r_pipeline.video_understanding.actions.tsm_inference import load_tsm

    assert load_tsm(tsm["checkpoint"][0], device="cpu")[1]["config"].roi == 0.8


def test_exported_models_are_reused_instead_of_retrained(chain):
    import json

    from h2r_pipeline import cli
    from h2r_pipeline.definitions import defs

    root, _ = chain
    assert cli.main(["--data-root", str(root), "export-models", "--made-by", "pytest"]) == 0
    for name in ("tsm_smoke", "namer_smoke", "video2command_smoke"):
        manifest = json.loads((root / "models" / name / "manifest.json").read_text())
        assert manifest["made_by"] == "pytest" and manifest["size_bytes"] > 0
    res = defs.resolve_job_def("models_job").execute_in_process(
        instance=dg.DagsterInstance.ephemeral(), raise_on_error=False)
    assert res.success
    cat = Catalog(root / "h2r.duckdb", root / "warehouse")
    for view in ("tsm_model", "object_namer_model", "video2command_model"):
        assert cat.query(f"SELECT source FROM {view}")["source"].tolist() == ["committed"]
