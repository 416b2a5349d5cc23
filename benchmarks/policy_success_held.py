"""Success of the committed policies under the authors' definition (10 held steps) beside the
single-step rate, on held-out evaluation seeds (``splits.RL_EVALUATION``). With ``--planner``
the scripted planner they imitate is measured instead: the ceiling for behaviour cloning.

    python benchmarks/policy_success_held.py [--episodes 100] [--actions reach pick move put]
        [--policies data/policies | --planner] [--out table.csv]
"""

from __future__ import annotations

import argparse
import time

import torch

from h2r_pipeline import model_store, splits
from h2r_pipeline.robot_imitation import evaluation, planner
from h2r_pipeline.robot_imitation.policy import load_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--actions", nargs="+", default=["reach", "pick", "move", "put"])
    ap.add_argument("--policies", default="data/policies")
    ap.add_argument("--seed", type=int, default=splits.RL_EVALUATION.start)
    ap.add_argument("--planner", action="store_true",
                    help="measure the scripted planner instead of the committed policies")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    import pandas as pd

    tables = []
    for action in args.actions:
        t0 = time.time()
        make_env = evaluation.evaluation_env_factory(action)
        if args.planner:
            driver = planner.PlannerDriver(make_env)
            table = evaluation.evaluate_policy_thresholds(
                driver, driver.make_env, n_episodes=args.episodes, seed=args.seed, action=action)
            table["trained_with"] = "scripted planner (no training)"
        else:
            policy = load_policy(model_store.committed_policy_dir(action, root=args.policies))
            # in the policy's own action mode (the committed reach takes Cartesian tip steps)
            table = evaluation.evaluate_policy_thresholds(
                policy, evaluation.policy_env_factory(policy, action), n_episodes=args.episodes,
                seed=args.seed, action=action)
            table["trained_with"] = model_store.trained_with(policy.meta)
        tables.append(table)
        print(table[["action", "threshold_cm", "success_rate", "wilson_low",
                     "single_step_success_rate", "mean_episode_length"]].to_string(index=False),
              f"\n{action}: {time.time() - t0:.0f} s", flush=True)
    df = pd.concat(tables, ignore_index=True)
    if args.out:
        df.to_csv(args.out, index=False)


if __name__ == "__main__":
    main()
