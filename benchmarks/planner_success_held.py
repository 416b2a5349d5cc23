"""Success of the scripted planner alone under the authors' definition (10 held steps) beside
the single-step rate, on held-out evaluation seeds (``splits.RL_EVALUATION``): the ceiling the
behaviour-cloned policies can reach by imitating it.

    python benchmarks/planner_success_held.py [--episodes 100] [--actions reach pick move put]
        [--out table.csv]
"""

from __future__ import annotations

import argparse
import time

import pandas as pd

from h2r_pipeline import splits
from h2r_pipeline.robot_imitation import evaluation, planner


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--actions", nargs="+", default=["reach", "pick", "move", "put"])
    ap.add_argument("--seed", type=int, default=splits.RL_EVALUATION.start)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    tables = []
    for action in args.actions:
        t0 = time.time()
        driver = planner.PlannerDriver(evaluation.evaluation_env_factory(action))
        table = evaluation.evaluate_policy_thresholds(
            driver, driver.make_env, n_episodes=args.episodes, seed=args.seed, action=action,
            algorithm="scripted_planner")
        tables.append(table)
        print(table[["action", "threshold_cm", "success_rate", "wilson_low",
                     "single_step_success_rate", "mean_episode_length"]].to_string(index=False),
              f"\n{action}: {time.time() - t0:.0f} s", flush=True)
    df = pd.concat(tables, ignore_index=True)
    if args.out:
        df.to_csv(args.out, index=False)


if __name__ == "__main__":
    main()
