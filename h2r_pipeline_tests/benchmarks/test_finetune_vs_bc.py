"""benchmarks/finetune_vs_bc.py's commit gate: a fine-tune that does not beat its start is
refused unless ``--below-start`` is given, and then its manifest says so (real committed
policy folders copied to a temporary repository root; the evaluation rows are given)."""

import argparse
import importlib.util
import json
import shutil
from pathlib import Path

import pandas as pd

from h2r_pipeline import settings

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "finetune_vs_bc.py"
_spec = importlib.util.spec_from_file_location("finetune_vs_bc", _PATH)
finetune_vs_bc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(finetune_vs_bc)

MOVE = settings.REPO_ROOT / "data" / "policies" / "move"


def _rows(tuned: float, start: float) -> list[dict]:
    return [{"role": role, "action": "move", "threshold_cm": 2.0, "success_rate": rate,
             "algorithm": role, "policy": role}
            for role, rate in (("fine-tuned", tuned), ("start", start))]


def _setup(tmp_path, monkeypatch):
    root = tmp_path / "repo"
    (root / "data" / "policies" / "move").mkdir(parents=True)
    tuned, start = tmp_path / "tuned", root / "data" / "policies" / "move" / "bc_start"
    shutil.copytree(MOVE, tuned, ignore=shutil.ignore_patterns("bc_start", "evaluation"))
    shutil.copytree(MOVE / "bc_start", start, ignore=shutil.ignore_patterns("evaluation"))
    monkeypatch.setattr(settings, "REPO_ROOT", root)
    for path in (tuned, start):  # the episodes an evaluation would have rolled out
        finetune_vs_bc.EPISODES[str(path)] = ("sha", pd.DataFrame({"episode": [0]}))
    return root, str(tuned), str(start)


def test_a_fine_tune_that_ties_its_start_is_refused_without_below_start(tmp_path, monkeypatch,
                                                                        capsys):
    root, tuned, start = _setup(tmp_path, monkeypatch)
    args = argparse.Namespace(episodes=100, eval_seed=100000, made_by="cmd", below_start=False)
    finetune_vs_bc.commit("move", tuned, start, _rows(0.95, 0.95), args)
    assert "does not beat its start 0.95: not committed" in capsys.readouterr().out
    assert not (root / "data" / "policies" / "move" / "policy.json").exists()


def test_below_start_commits_and_the_manifest_says_it_trails(tmp_path, monkeypatch):
    root, tuned, start = _setup(tmp_path, monkeypatch)
    steps = json.loads((Path(tuned) / "policy.json").read_text())["steps"]
    # the run's curve goes on past the committed stage: the picture stops at its steps
    curve = ["episode,steps,seconds,return,discounted_return,length,is_success,"
             "final_distance,termination_reason"]
    curve += [f"{i},{i * 100},1.0,1.0,1.0,100,True,0.01,timeout"
              for i in range(1, steps // 100 + 21)]
    (Path(tuned) / "curve.csv").write_text("\n".join(curve) + "\n")
    drawn = {}
    monkeypatch.setattr(finetune_vs_bc.E, "plot_training_curves",
                        lambda curves, path, title: drawn.update(curves=curves, title=title))
    args = argparse.Namespace(episodes=100, eval_seed=100000, made_by="cmd", below_start=True)
    finetune_vs_bc.commit("move", tuned, start, _rows(0.91, 0.93), args)
    [rows] = drawn["curves"].values()
    assert max(r["steps"] for r in rows) == steps and len(rows) == steps // 100
    assert drawn["title"] == f"move fine-tuning (first {steps} steps)"
    dest = root / "data" / "policies" / "move"
    manifest = json.loads((dest / "manifest.json").read_text())
    assert manifest["versus_start"].startswith("trails its start: 0.91 against 0.93")
    assert json.loads((dest / "policy.json").read_text())["init_policy"]["path"] == \
        "data/policies/move/bc_start"
    assert len(list((dest / "evaluation").glob("*.parquet"))) == 1
    # a win needs no flag and says so
    finetune_vs_bc.commit("move", tuned, start, _rows(0.97, 0.93), argparse.Namespace(
        episodes=100, eval_seed=100000, made_by="cmd", below_start=False))
    assert json.loads((dest / "manifest.json").read_text())["versus_start"].startswith(
        "beats its start: 0.97 against 0.93")
