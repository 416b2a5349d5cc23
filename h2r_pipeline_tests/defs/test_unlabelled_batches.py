"""A folder of videos without labels, and one partly labelled, through the whole chain.

The user's case: a folder of recordings with no annotations.csv gets a command and an
execution outcome for every video (`h2r batch add/run`, as a user without the UI would); a
batch whose annotations.csv labels only some videos, some in free noun phrases, gets the same,
and its labels fill the evaluation tables. The committed quick models (data/models/) run the
chain, as they would for a user; the synthetic videos stand in for phone recordings.
"""

import shutil
from pathlib import Path

import dagster as dg
import pandas as pd
import pytest

from h2r_pipeline import cli
from h2r_pipeline.storage.catalog import Catalog
from h2r_pipeline.synthetic import SynthConfig, generate_batch
from h2r_pipeline.vocabulary import COLOURS

#: the repository's committed models (data/models/), read in place
REPO_MODELS = Path(__file__).resolve().parents[2] / "data" / "models"


def _drop_colours(command: str) -> str:
    """``put red block into yellow bowl`` -> ``put block into bowl``: a free noun phrase form."""
    return " ".join(w for w in command.split() if w not in COLOURS)


@pytest.fixture(scope="module")
def user_batches(tmp_path_factory):
    home = tmp_path_factory.mktemp("dagster_home")
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    root = tmp_path_factory.mktemp("user") / "data"
    (root / "raw").mkdir(parents=True)
    (root / "models").symlink_to(REPO_MODELS)
    mixed = root / "raw" / "mixed"
    generate_batch(mixed, SynthConfig(n_videos=4, seed=5, size=(160, 120), fps=10,
                                      test_fraction=1.0, actions=("pick", "put_into", "reach",
                                                                  "push_left")))
    truth = pd.read_csv(mixed / "annotations.csv", keep_default_na=False)
    # the phone batch: the same recordings renamed, no annotations.csv and nothing else
    phone = root / "raw" / "phone"
    phone.mkdir()
    for i, f in enumerate(truth["file"]):
        shutil.copy(mixed / f, phone / f"IMG {i:04d}.mp4")
    (mixed / "frame_truth.parquet").unlink()
    # the mixed batch: video 0 fully labelled, 1 with a row but empty labels, 2 with a free
    # noun-phrase command only, 3 without a row
    rows = truth.iloc[:3][["video_id", "file"]].assign(action="", object="", target="",
                                                      command="", split="")
    rows.loc[0, ["action", "command"]] = truth.loc[0, ["action", "command"]].tolist()
    rows.loc[2, "command"] = _drop_colours(truth.loc[2, "command"])
    rows.to_csv(mixed / "annotations.csv", index=False)

    with pytest.MonkeyPatch.context() as env:
        for name, value in (("H2R_DATA_ROOT", root), ("H2R_PROFILE", "quick"),
                            ("DAGSTER_HOME", home)):
            env.setenv(name, str(value))
        yield root, truth, rows


@pytest.fixture(scope="module")
def ran(user_batches):
    root, truth, rows = user_batches
    args = ["--data-root", str(root), "batch"]
    assert cli.main([*args, "add", "phone"]) == 0
    # the rendered videos stand in for phone recordings, but the pretrained palm model that
    # `auto` gives recorded footage misses the renderer's cartoon hand (benchmarks/real_clips.py
    # measures it on real clips), so this batch names the detector made for the renders
    assert cli.main([*args, "run", "phone", "--detector", "classical"]) == 0
    assert cli.main([*args, "run", "mixed"]) == 0
    from h2r_pipeline.definitions import defs

    for job in ("models_job", "video_evaluation_job"):  # the BLEU baseline needs its model
        res = defs.resolve_job_def(job).execute_in_process(instance=dg.DagsterInstance.get(),
                                                           raise_on_error=False)
        assert res.success, job
    return root, truth, rows, Catalog(root / "h2r.duckdb", root / "warehouse")


def test_batch_add_registers_a_partition_in_the_instance(ran):
    instance = dg.DagsterInstance.get()
    assert set(instance.get_dynamic_partitions("video_batches")) == {"phone", "mixed"}


def test_unlabelled_folder_gets_a_command_and_an_outcome_for_every_video(ran):
    root, truth, _, cat = ran
    videos = cat.query("SELECT * FROM raw_videos WHERE partition = 'phone' ORDER BY video_id")
    assert videos["video_id"].tolist() == [f"IMG_{i:04d}" for i in range(4)]
    assert cat.query("SELECT count(*) AS n FROM annotations WHERE partition = 'phone'")["n"][0] == 0
    done = cat.query("SELECT * FROM command_execution WHERE partition = 'phone' ORDER BY video_id")
    assert done["video_id"].tolist() == videos["video_id"].tolist()
    assert done["outcome"].isin(["executed_success", "executed_failure", "not_a_robot_primitive",
                                 "no_command", "cannot_ground"]).all()
    assert done["matches_ground_truth"].isna().all()
    # a robot command runs in the simulated scene (the planner: no policy was trained here)
    executed = done[done["outcome"].str.startswith("executed")]
    assert len(executed) and set(executed["used"]) == {"planner"}


def test_partly_labelled_batch_runs_every_video_and_keeps_labels_apart(ran):
    root, truth, rows, cat = ran
    cmds = cat.query("SELECT video_id, command FROM commands WHERE partition = 'mixed' "
                     "ORDER BY video_id")
    assert cmds["video_id"].tolist() == sorted(truth["video_id"])
    done = cat.query("SELECT video_id, outcome, matches_ground_truth FROM command_execution "
                     "WHERE partition = 'mixed' ORDER BY video_id")
    assert len(done) == 4
    labels = cat.query("SELECT * FROM annotations WHERE partition = 'mixed' ORDER BY video_id")
    # the empty row and the video without a row have no ground truth
    assert labels["video_id"].tolist() == [truth.loc[0, "video_id"], truth.loc[2, "video_id"]]
    assert labels["command"].tolist() == [truth.loc[0, "command"],
                                          _drop_colours(truth.loc[2, "command"])]
    scored = done.set_index("video_id")["matches_ground_truth"]
    assert scored.notna().tolist() == [True, False, True, False]
    # inference tables carry no label column
    for view in ("raw_videos", "action_labels", "commands"):
        cols = set(cat.query(f"SELECT * FROM {view} LIMIT 0").columns)
        assert not cols & {"true_action", "ground_truth", "object", "target"}, view


def test_labels_fill_the_evaluation_tables_for_the_labelled_videos_only(ran):
    root, truth, rows, cat = ran
    acc = cat.query("SELECT * FROM action_accuracy")
    # video 0's action label, and video 2's implied by its command
    assert acc["clips"].tolist() == [2]
    bleu = cat.query("SELECT * FROM command_bleu WHERE style = 'corpus'")
    assert set(bleu["videos"]) == {2}  # the two videos with a command label
    assert set(bleu["method"]) == {"ours", "ours w/o key frame", "ours w/o object sel.",
                                   "video2command"}


def _token_f1(hypothesis: str, reference: str) -> float:
    """F1 of the words two commands share (as bags of words)."""
    from collections import Counter

    h, r = Counter(hypothesis.split()), Counter(reference.split())
    common = sum((h & r).values())
    return 0.0 if not common else 2 * common / (sum(h.values()) + sum(r.values()))


def test_unlabelled_commands_agree_with_the_ground_truth_the_pipeline_never_saw(ran):
    """The phone batch's videos are the rendered ones whose commands the test keeps to itself:
    each command must share more words with its own video's ground truth than with the other
    videos' (a command unrelated to its video fails), and reach a token-F1 floor."""
    root, truth, _, cat = ran
    cmds = cat.query("SELECT video_id, command FROM commands WHERE partition = 'phone' "
                     "ORDER BY video_id")["command"].tolist()
    refs = truth["command"].tolist()
    own = [_token_f1(c, r) for c, r in zip(cmds, refs, strict=True)]
    others = [_token_f1(c, r) for i, c in enumerate(cmds) for j, r in enumerate(refs) if i != j]
    shown = list(zip(cmds, refs, strict=True))
    assert sum(own) / len(own) >= 0.6, shown
    assert sum(own) / len(own) > sum(others) / len(others) + 0.15, shown
