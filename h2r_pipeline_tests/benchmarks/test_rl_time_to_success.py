"""benchmarks/rl_time_to_success.py keeps every stage's policy (real tiny TD3 runs in the real
PyBullet env): the next stage overwrites ``policy/``, the kept copy stays the stage's own."""

import importlib.util
from pathlib import Path

from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.policy import load_policy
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
