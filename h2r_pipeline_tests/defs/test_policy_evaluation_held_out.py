"""``policy_evaluation`` on the committed policies, invoked directly: it names what ran and
refuses scenes that trained a policy (cheap: no training, two episodes)."""

import dagster as dg
import pandas as pd

from h2r_pipeline.defs import robot
from h2r_pipeline.defs.common import H2RPaths, H2RProfile
from h2r_pipeline.model_store import committed_policy_dir
from h2r_pipeline.robot_imitation.policy import load_policy


def _cards() -> pd.DataFrame:
    rows = []
    for action in ("pick", "move"):
        d = committed_policy_dir(action)
        rows.append({"action": action, "algorithm": "td3", "policy_path": str(d),
                     "policy_sha256": load_policy(d).sha256})
    return pd.DataFrame(rows, columns=robot.POLICY_COLUMNS)


def _run(tmp_path, seed: int):
    with dg.build_asset_context() as context:
        out = list(robot.policy_evaluation(
            context, robot.EvaluationParams(episodes=2, n_objects=4, seed=seed),
            H2RPaths(root=str(tmp_path)), H2RProfile(name="smoke"), _cards(),
            pd.DataFrame(columns=robot.POLICY_COLUMNS)))
    table = next(o for o in out if isinstance(o, dg.Output)).value
    check = next(o for o in out if isinstance(o, dg.AssetCheckResult))
    return table, check


def test_committed_policies_are_evaluated_on_held_out_seeds_under_their_real_names(tmp_path):
    table, check = _run(tmp_path, robot.EvaluationParams().seed)
    assert check.passed and check.check_name == robot.HELD_OUT_CHECK
    names = dict(zip(table["action"], table["trained_with"], strict=False))
    assert names == {"pick": "bc (20k updates, expert tip_controller) + dagger (3 rounds, 12k "
                             "updates) + td3 (4k updates, 500 actor, residual 0.1, observation "
                             "paper+hold)",
                     "move": "bc (20k updates, expert tip_controller) + dagger (3 rounds, 12k "
                             "updates) + td3 (14k updates, 5500 actor, residual 0.1, "
                             "observation paper+hold)"}
    # Table 7's algorithm says what ran; the slot's RL algorithm is ``learner``
    algorithms = dict(zip(table["action"], table["algorithm"], strict=False))
    assert algorithms == {"pick": "td3 (from bc+dagger)", "move": "td3 (from bc+dagger)"}
    assert set(table["learner"]) == {"td3"}
    assert set(table["seeds"]) == {"100000..100001"}
    assert table["single_step_success_rate"].ge(table["success_rate"]).all()


def test_the_old_evaluation_seed_is_refused_and_the_overlap_named(tmp_path):
    # 10_000 was policy_evaluation's seed: the first demonstration scenes of every policy
    table, check = _run(tmp_path, 10_000)
    assert not check.passed and table.empty
    assert check.metadata["overlaps"].value == {
        "td3 pick": ["evaluation seeds 10000..10001 were demonstrations seeds of training "
                     "([10000, 10200))"],
        "td3 move": ["evaluation seeds 10000..10001 were demonstrations seeds of training "
                     "([10000, 10200))"]}
