"""benchmarks/rl_time_to_success.py: every stage's policy is kept (real tiny TD3 runs in the real
PyBullet env: the next stage overwrites ``policy/``, the kept copy stays the stage's own), and
committing with --evaluate-policy records how the policy was chosen and a second held-out
evaluation beside the first (real PyBullet episodes of the committed from-scratch reach)."""

import importlib.util
import json
import sys
from pathlib import Path

from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.settings import REPO_ROOT
from h2r_pipeline_tests.robot_imitation.tiny_rl import SMALL_ENV, tiny_config

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "rl_time_to_success.py"
_spec = importlib.util.spec_from_file_location("rl_time_to_success", _PATH)
rl_time_to_success = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rl_time_to_success)


def test_each_stage_policy_is_kept_under_its_steps(tmp_path):
    cfg = tiny_config("td3")
    kept = {}
    for steps in (60, 120):
        res = T.train_policy("reach", "td3", cfg, tmp_path, seed=0, total_steps=steps,
                             env_kwargs=SMALL_ENV)
        kept[steps] = rl_time_to_success.keep_stage_policy(res, tmp_path)
        assert kept[steps] == tmp_path / f"policy_{steps}"
    first, last = load_policy(kept[60]), load_policy(kept[120])
    assert first.meta["steps"] == 60 and last.meta["steps"] == 120
    assert first.sha256 != last.sha256
    # policy/ now holds the last stage; the first stage's copy is unchanged
    assert load_policy(tmp_path / "policy").sha256 == last.sha256
    # keeping a stage again replaces its copy
    again = rl_time_to_success.keep_stage_policy(res, tmp_path)
    assert load_policy(again).sha256 == last.sha256


def test_the_manifest_records_the_selection_rule_and_both_seed_sets(tmp_path, monkeypatch):
    rule = tmp_path / "rule.txt"
    rule.write_text("the best stage on the selection scenes\n")
    dest = tmp_path / "committed"
    src = REPO_ROOT / "data" / "policies" / "reach" / "sac_scratch"
    monkeypatch.setattr(sys, "argv", [
        "rl_time_to_success.py", "--action", "reach", "--evaluate-policy", str(src),
        "--episodes", "1", "--eval-seed", "100000", "--also-eval-seed", "100100",
        "--selection", f"@{rule}", "--commit-to", str(dest), "--made-by", "the training run"])
    rl_time_to_success.main()

    manifest = json.loads((dest / "manifest.json").read_text())
    assert manifest["command"] == "the training run"
    assert manifest["selection"] == "the best stage on the selection scenes"
    assert manifest["eval_seeds"] == "100000..100000"
    assert sum(manifest["endings"].values()) == 1
    [other] = manifest["other_evaluations"]
    assert other["eval_seed"] == 100100 and other["eval_seeds"] == "100100..100100"
    assert sum(other["endings"].values()) == 1
    assert [r["threshold_cm"] for r in other["evaluation"]] == [1.0, 2.0, 3.0, 4.0]
    assert all(r["episodes"] == 1 for r in other["evaluation"])
    assert manifest["steps"] > 0 and manifest["cpu_s"] > 0 and manifest["wall_clock_s"] > 0


def test_selection_is_left_out_of_the_manifest_when_not_given(tmp_path, monkeypatch):
    dest = tmp_path / "committed"
    src = REPO_ROOT / "data" / "policies" / "reach" / "sac_scratch"
    monkeypatch.setattr(sys, "argv", [
        "rl_time_to_success.py", "--action", "reach", "--evaluate-policy", str(src),
        "--episodes", "1", "--commit-to", str(dest)])
    rl_time_to_success.main()
    manifest = json.loads((dest / "manifest.json").read_text())
    assert "selection" not in manifest and manifest["other_evaluations"] == []
