"""benchmarks/stage_success.py: every stage policy of a run is scored once on the same seeded
scenes (real PyBullet episodes, tiny real TD3 policies), stored rows are not scored again, and
scenes a policy trained on are refused."""

import importlib.util
import shutil
from pathlib import Path

import pandas as pd
import pytest

from h2r_pipeline.model_store import policy_training_seeds
from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.splits import RL_SEED_SELECTION
from h2r_pipeline_tests.robot_imitation.tiny_rl import SMALL_ENV, tiny_config

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "stage_success.py"
_spec = importlib.util.spec_from_file_location("stage_success", _PATH)
stage_success = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(stage_success)


@pytest.fixture(scope="module")
def staged_run(tmp_path_factory) -> Path:
    """A TD3 run of two stages (60 and 120 steps), each stage's policy kept as policy_<steps>."""
    root = tmp_path_factory.mktemp("run")
    cfg = tiny_config("td3")
    for steps in (60, 120):
        res = T.train_policy("reach", "td3", cfg, root / "train", seed=0, total_steps=steps,
                             env_kwargs=SMALL_ENV)
        shutil.copytree(res.policy_path, root / f"policy_{steps}")
    return root


def test_each_stage_is_scored_once_and_plotted(staged_run, tmp_path, monkeypatch, capsys):
    csv, png = tmp_path / "stages.csv", tmp_path / "stages.png"
    argv = ["--action", "reach", "--episodes", "2", "--run", f"td3 seed 0={staged_run}",
            "--csv", str(csv), "--figure", str(png)]
    assert stage_success.main(argv) == 0
    rows = pd.read_csv(csv)
    assert sorted(rows["steps"].unique()) == [60, 120]
    assert len(rows) == 8  # 2 stages x thresholds 1-4 cm
    assert set(rows["eval_seed"]) == {RL_SEED_SELECTION.start}
    assert set(rows["algorithm"]) == {load_policy(staged_run / "policy_60").algorithm}
    assert rows["success_rate"].between(0, 1).all()
    assert (rows["wilson_low"] <= rows["success_rate"]).all()
    assert png.is_file() and png.stat().st_size > 0

    def no_scoring(*a, **k):
        raise AssertionError("a stored stage was scored again")

    monkeypatch.setattr(stage_success, "score_stage", no_scoring)
    capsys.readouterr()
    assert stage_success.main(argv) == 0
    pd.testing.assert_frame_equal(pd.read_csv(csv), rows)


def test_scenes_a_stage_trained_on_are_refused(staged_run, tmp_path):
    meta = load_policy(staged_run / "policy_60").meta
    first = min(lo for lo, _ in policy_training_seeds(meta).values())
    with pytest.raises(SystemExit, match="were .* seeds of training"):
        stage_success.score_stage("reach", "td3", staged_run / "policy_60", 2, first)


def test_the_best_stage_breaks_ties_at_2cm_by_the_wider_thresholds_then_fewer_steps():
    def stage(steps, at):  # at: success at 1-4 cm
        return [dict(label="td3", algorithm="td3", steps=steps, threshold_cm=float(t),
                     success_rate=r, policy_dir=f"p{steps}") for t, r in zip((1, 2, 3, 4), at, strict=True)]

    rows = pd.DataFrame(stage(20, (0, 0, 0.1, 0.2)) + stage(40, (0, 0, 0.1, 0.3))
                        + stage(60, (0, 0, 0.0, 0.5)))
    assert stage_success.best_stage(rows, "td3")["steps"] == 40
    rows = pd.DataFrame(stage(20, (0, 0.5, 0.6, 0.6)) + stage(40, (0, 0.5, 0.6, 0.6))
                        + stage(60, (0, 0.4, 0.9, 0.9)))
    best = stage_success.best_stage(rows, "td3")
    assert best["steps"] == 20 and best["threshold_cm"] == 2.0 and best["success_rate"] == 0.5


def test_rates_read_back_from_the_csv_tie_with_fresh_ones(tmp_path):
    rows = pd.DataFrame([dict(label="td3", steps=s, threshold_cm=float(t), policy_dir=f"p{s}",
                              success_rate=r) for s, at in ((20, (0, 0, 1 / 30, 4 / 30)),
                                                            (80, (0, 0, 1 / 30, 1 / 30)))
                         for t, r in zip((1, 2, 3, 4), at, strict=True)])
    rows.iloc[:4].to_csv(tmp_path / "r.csv", index=False)
    mixed = pd.concat([pd.read_csv(tmp_path / "r.csv"), rows.iloc[4:]], ignore_index=True)
    assert stage_success.best_stage(mixed, "td3")["steps"] == 20
