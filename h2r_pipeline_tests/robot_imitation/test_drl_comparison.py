"""The DRL comparison's protocol, runs and tables (real env, real SB3, smoke profile)."""

import math

import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.robot_imitation import drl_comparison as dc
from h2r_pipeline.robot_imitation.rl_configs import PPOConfig, SACConfig, TD3Config
from h2r_pipeline.settings import DRL_COMPARISON_PROFILES
from h2r_pipeline.splits import RL_EVALUATION

SMOKE = DRL_COMPARISON_PROFILES["smoke"]
QUICK = DRL_COMPARISON_PROFILES["quick"]


def test_a_partition_holds_both_priors_and_the_paper_td3_only_where_the_profile_runs_it():
    cells = dc.cells_of_partition("pick", "sac-s1", QUICK)
    assert [(c.prior, c.seed, c.algorithm) for c in cells] == [("demos", 1, "sac"),
                                                               ("none", 1, "sac")]
    assert dc.cells_of_partition("reach", "td3_paper-s0", QUICK) == [
        dc.Cell("reach", "td3_paper", "none", 0)]
    assert dc.cells_of_partition("put", "td3_paper-s0", QUICK) == []  # reach only in quick
    assert dc.cells_of_partition("reach", "td3_paper-s1", QUICK) == []  # one seed
    with pytest.raises(ValueError, match="expected <algorithm>-s<seed>"):
        dc.cells_of_partition("reach", "a2c-s0", QUICK)
    with pytest.raises(ValueError, match="unknown action"):
        dc.cells_of_partition("push", "td3-s0", QUICK)


def test_every_partition_key_is_a_profile_cell_or_explicitly_outside_it():
    cells = dc.profile_cells(QUICK)
    # 5 algorithms x 4 actions x 2 priors x 3 seeds, plus the paper TD3 on reach
    assert len(cells) == 5 * 4 * 2 * 3 + 1 and len(set(cells)) == len(cells)
    assert cells[0].algorithm == "td3_paper"
    from_partitions = {c for a in ("reach", "pick", "move", "put") for r in dc.partition_runs()
                       for c in dc.cells_of_partition(a, r, QUICK)}
    assert from_partitions == set(cells)


def test_the_protocol_gives_every_algorithm_the_same_prior_budget_and_start():
    demos = {a: dc.cell_config(dc.Cell("move", a, "demos", 0), QUICK) for a in dc.ALGORITHMS}
    none = {a: dc.cell_config(dc.Cell("move", a, "none", 0), QUICK) for a in dc.ALGORITHMS}
    for cfg in demos.values():
        assert (cfg.demo_episodes, cfg.bc_updates) == (QUICK.demo_episodes, QUICK.bc_updates)
        assert cfg.freeze_normalizer_after == 0
    for cfg in none.values():
        assert cfg.demo_episodes == 0 and cfg.bc_updates == 0
        assert cfg.freeze_normalizer_after == QUICK.learning_starts
    for a in ("td3", "ddpg", "sac"):
        assert isinstance(demos[a], (TD3Config, SACConfig))
        assert demos[a].learning_starts == 0  # the cloned actor acts from the first step
        assert none[a].learning_starts == QUICK.learning_starts
        assert demos[a].train_freq == none[a].train_freq == QUICK.off_policy["train_freq"]
    for a in ("ppo", "asym_ppo"):
        assert isinstance(demos[a], PPOConfig) and demos[a].n_steps == QUICK.on_policy["n_steps"]
    assert {dc.cell_steps(dc.Cell("move", a, p, 0), QUICK) for a in dc.ALGORITHMS
            for p in dc.PRIORS} == {QUICK.steps}
    # TD3 keeps Table 4 inside the protocol
    assert (demos["td3"].learning_rate_actor, demos["td3"].policy_delay,
            demos["td3"].target_noise) == (4e-4, 2, 0.2)


def test_the_paper_td3_is_table_4_unchanged_and_trains_longer():
    cfg = dc.cell_config(dc.Cell("reach", "td3_paper", "none", 0), QUICK)
    paper = TD3Config.paper()
    for field in ("learning_rate_actor", "learning_rate_critic", "batch_size", "gamma", "tau",
                  "policy_delay", "exploration_noise", "target_noise", "noise_clip",
                  "learning_starts", "train_freq", "buffer_size", "demo_episodes"):
        assert getattr(cfg, field) == getattr(paper, field), field
    assert dc.cell_steps(dc.Cell("reach", "td3_paper", "none", 0), QUICK) >= 200_000


@pytest.fixture(scope="module")
def ppo_cell(tmp_path_factory):
    root = tmp_path_factory.mktemp("drl")
    cell = dc.Cell("reach", "ppo", "demos", 0)
    return root, cell, dc.run_cell(cell, "smoke", root / "runs", log=lambda _m: None)


def test_a_trained_cell_is_evaluated_on_held_out_scenes_and_stored(ppo_cell):
    root, cell, result = ppo_cell
    assert result.meta["source"] == "trained"
    assert result.table["threshold_cm"].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert (result.table["episodes"] == SMOKE.evaluation_episodes).all()
    assert result.episodes["seed"].min() == RL_EVALUATION.start
    assert result.meta["trained_with"].startswith(f"bc ({SMOKE.bc_updates} updates) + ppo")
    assert result.meta["steps"] >= SMOKE.steps and len(result.curve) > 0
    for name in dc.CELL_FILES:
        assert (result.directory / name).is_file()
    again = dc.run_cell(cell, "smoke", root / "runs", allow_training=False)
    assert again.meta["source"] == "run store"
    pd.testing.assert_frame_equal(again.table, result.table)


def test_a_cell_is_reused_from_the_committed_store_and_never_trained_unasked(ppo_cell, tmp_path):
    root, cell, result = ppo_cell
    committed = tmp_path / "committed"
    assert dc.commit_results(root / "runs", committed, "smoke") == 1
    assert not list((committed / "smoke" / "reach" / cell.name).glob("train*"))  # no checkpoints
    hit = dc.run_cell(cell, "smoke", tmp_path / "empty", committed_root=committed,
                      allow_training=False)
    assert hit.meta["source"] == "committed"
    with pytest.raises(dc.CellNotAvailable, match="training is not allowed"):
        dc.run_cell(dc.Cell("reach", "ppo", "none", 0), "smoke", tmp_path / "empty",
                    committed_root=committed, allow_training=False)


def test_a_stored_cell_made_under_another_protocol_is_not_reused(ppo_cell):
    root, cell, _ = ppo_cell
    key = dc.cell_key(cell, SMOKE)
    assert dc.load_cell(dc.cell_dir(root / "runs", "smoke", cell), cell, key, "x") is not None
    other = dc.cell_key(cell, QUICK)
    assert other != key
    assert dc.load_cell(dc.cell_dir(root / "runs", "smoke", cell), cell, other, "x") is None


@pytest.mark.parametrize("algorithm", ["sac", "asym_ppo"])
def test_demonstrations_seed_every_algorithm(tmp_path, algorithm):
    result = dc.run_cell(dc.Cell("reach", algorithm, "demos", 1), "smoke", tmp_path,
                         log=lambda _m: None)
    assert result.meta["trained_with"].startswith(f"bc ({SMOKE.bc_updates} updates)")
    assert result.table["success_rate"].between(0, 1).all()


def _rows(algorithm, prior, seed, rate, episodes=50, ret=1.0):
    return pd.DataFrame([{"action": "reach", "algorithm": algorithm, "prior": prior,
                          "seed": seed, "threshold_cm": t, "success_rate": rate,
                          "episodes": episodes, "avg_discounted_return": ret,
                          "final_return_median": ret, "steps": 4000, "train_seconds": 60.0,
                          "steps_to_90": 3000.0 if rate >= 0.9 else math.nan}
                         for t in (1.0, 2.0)])


def test_the_table_pools_seeds_with_a_wilson_interval_and_names_the_best():
    from h2r_pipeline.robot_imitation.evaluation import wilson_interval

    rows = pd.concat([_rows("td3", "demos", 0, 0.9), _rows("td3", "demos", 1, 0.5),
                      _rows("td3", "demos", 2, 0.7), _rows("sac", "demos", 0, 0.2),
                      _rows("sac", "demos", 1, 0.3), _rows("sac", "demos", 2, 0.1)])
    table = dc.comparison_table(rows)
    td3 = table[(table["algorithm"] == "td3") & (table["threshold_cm"] == 2.0)].iloc[0]
    assert td3["episodes"] == 150 and td3["success_rate"] == pytest.approx(105 / 150)
    assert (td3["wilson_low"], td3["wilson_high"]) == pytest.approx(wilson_interval(105, 150))
    assert td3["success_seed_std"] == pytest.approx(np.std([0.9, 0.5, 0.7]))
    assert td3["seeds_reaching_90"] == 1 and td3["steps_to_90_median"] == 3000.0
    best = dc.best_algorithms(table).iloc[0]
    assert (best["best"], best["runner_up"]) == ("td3", "sac")
    assert best["margin"] == pytest.approx(105 / 150 - 30 / 150)


def test_steps_to_90_percent_reads_the_rolling_training_success():
    curve = pd.DataFrame({"steps": np.arange(1, 61) * 100, "seconds": np.arange(1, 61) * 2.0,
                          "is_success": [False] * 30 + [True] * 30})
    steps, seconds = dc.first_success_step(curve, rate=0.9, window=10)
    assert steps == 3900 and seconds == 78.0  # the 39th episode: 9 of the last 10
    assert math.isnan(dc.first_success_step(curve.iloc[:30], window=10)[0])


def test_the_committed_comparison_is_complete_under_the_current_protocol():
    """The demo and "Materialize all" reuse these results: a change of the protocol or of a
    configuration that alters a cell's key shows here, before the demo would fail on it."""
    from pathlib import Path

    root = Path(dc.__file__).resolve().parents[2] / "data" / "drl_comparison"
    missing = []
    for name in dc.profile_family("quick"):  # quick and its tier 1
        prof = dc.comparison_profile(name)
        missing += [f"{name}/{c.action}/{c.name}" for c in dc.profile_cells(prof)
                    if dc.load_cell(dc.cell_dir(root, name, c), c, dc.cell_key(c, prof),
                                    "committed") is None]
    assert not missing, (f"{len(missing)} committed cells do not match the quick protocol, e.g. "
                         f"{missing[:3]}: rerun `drl_comparison run` and "
                         "benchmarks/commit_comparison.py")


def test_every_committed_policy_has_its_evaluation_under_the_current_env_code():
    """The demo's Table 7 reads these instead of rolling out 20 policies (about 8 minutes):
    an edit of the env or evaluation code changes the key, and shows here first."""
    from pathlib import Path

    from h2r_pipeline import splits
    from h2r_pipeline.model_store import committed_policy_dir
    from h2r_pipeline.robot_imitation import evaluation as E
    from h2r_pipeline.robot_imitation.policy import load_policy
    from h2r_pipeline.settings import N_OBJECTS

    policies = Path(dc.__file__).resolve().parents[2] / "data" / "policies"
    stale = []
    for algorithm in ("td3", "sac", "ddpg", "ppo", "asym_ppo"):
        for action in ("reach", "pick", "move", "put"):
            d = committed_policy_dir(action, algorithm, root=policies)
            assert d is not None, f"{algorithm}/{action} is not committed"
            key = E.evaluation_key(load_policy(d).sha256, 100, splits.RL_EVALUATION.start,
                                   N_OBJECTS)
            if not (d / E.POLICY_EVALUATION_DIR / f"{key}.parquet").is_file():
                stale.append(f"{algorithm}/{action}")
    assert not stale, (f"{len(stale)} committed policies lack an evaluation under the current "
                       f"env and evaluation code, e.g. {stale[:3]}: rerun "
                       "benchmarks/commit_comparison.py (or copy a demo run's "
                       "data/artifacts/evaluation_cache entries into their evaluation/ folders)")


def test_the_committed_baselines_are_the_comparisons_seed_0_runs_with_demonstrations():
    import json
    from pathlib import Path

    from h2r_pipeline.model_store import committed_policy_dir
    from h2r_pipeline.robot_imitation.policy import load_policy

    policies = Path(dc.__file__).resolve().parents[2] / "data" / "policies"
    for algorithm in ("sac", "ddpg", "ppo", "asym_ppo"):
        for action in ("reach", "pick", "move", "put"):
            d = committed_policy_dir(action, algorithm, root=policies)
            assert d is not None, f"{algorithm}/{action} is not committed"
            policy = load_policy(d)
            assert policy.meta["comparison_cell"] == f"quick/{action}/{algorithm}-demos-s0"
            manifest = json.loads((d / "manifest.json").read_text())
            assert manifest["eval_episodes"] >= 100 and manifest["sha256"] == policy.sha256


TIER1_SMOKE = DRL_COMPARISON_PROFILES["tier1_smoke"]


def test_tier_1_runs_every_algorithm_from_scratch_on_reach_in_the_learnable_env():
    cells = dc.profile_cells(TIER1_SMOKE)
    assert {(c.action, c.prior) for c in cells} == {("reach", "none")}
    assert sorted({c.algorithm for c in cells}) == sorted(dc.ALGORITHMS)
    assert {c.seed for c in cells} == set(TIER1_SMOKE.seeds) and len(TIER1_SMOKE.seeds) >= 3
    assert dc.cells_of_partition("pick", "td3-s0", TIER1_SMOKE) == []
    # the quick profile's partitions carry its tier 1 beside its own cells
    assert ("tier1", dc.Cell("reach", "sac", "none", 0)) in dc.partition_cells(
        "reach", "sac-s0", "quick")
    assert all(name == "quick" for name, _ in dc.partition_cells("pick", "sac-s0", "quick"))
    # the same cell under the paper env and under the variant are different results
    cell = dc.Cell("reach", "td3", "none", 0)
    variant = dc.training_env_kwargs(TIER1_SMOKE)
    assert variant["action_mode"] == "cartesian" and variant["reward_config"] == "goal"
    from dataclasses import replace
    assert dc.cell_key(cell, TIER1_SMOKE) != dc.cell_key(
        cell, replace(TIER1_SMOKE, env_variant="paper"))


def test_a_tier_1_cell_trains_in_its_variant_and_is_evaluated_in_its_action_mode(tmp_path):
    from h2r_pipeline.robot_imitation.policy import load_policy

    result = dc.run_cell(dc.Cell("reach", "sac", "none", 0), "tier1_smoke", tmp_path,
                         log=lambda _m: None)
    assert result.meta["env_variant"] == "learnable_cartesian"
    policy_dir = next((tmp_path / "tier1_smoke" / "reach").glob("sac-none-s0/train-*"))
    meta = load_policy(next(policy_dir.glob("**/policy.json")).parent).meta
    assert meta["env_kwargs"]["action_mode"] == "cartesian"
    rows = dc.cell_rows(result)
    assert set(rows["env_variant"]) == {"learnable_cartesian"}
    assert (result.table["episodes"] == TIER1_SMOKE.evaluation_episodes).all()
    assert result.episodes["seed"].min() == RL_EVALUATION.start
    table = dc.comparison_table(rows)
    assert set(table["env_variant"]) == {"learnable_cartesian"}


def test_the_table_keeps_env_variants_apart_and_says_where_intervals_overlap():
    rows = pd.concat([_rows("td3", "none", 0, 0.9).assign(env_variant="learnable_cartesian"),
                      _rows("sac", "none", 0, 0.85).assign(env_variant="learnable_cartesian"),
                      _rows("td3", "none", 0, 0.0), _rows("sac", "none", 0, 0.02)])
    table = dc.comparison_table(rows)
    assert len(table[(table["algorithm"] == "td3") & (table["threshold_cm"] == 2.0)]) == 2
    best = dc.best_algorithms(table).set_index("env_variant")
    assert best.loc["learnable_cartesian", "best"] == "td3"
    assert best.loc["learnable_cartesian", "intervals_overlap"]  # 45/50 vs 42.5/50
    assert best.loc["paper", "best"] == "sac"
