"""Retrain a primitive from planner demonstrations that hold at the goal for the authors' 10
steps (the committed demonstrations ended at the first step within 2 mm, so the cloned actor
never saw a held goal), then evaluate it as Table 7 does (held 10 steps, held-out seeds).

    python benchmarks/rl_hold_retrain.py --action pick --out /tmp/hold_pick [--episodes 100]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import torch

from h2r_pipeline import splits
from h2r_pipeline.robot_imitation import evaluation, training
from h2r_pipeline.robot_imitation.env import EnvConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--action", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args()
    torch.set_num_threads(1)
    hold = EnvConfig(success_hold_steps=evaluation.SUCCESS_HOLD_STEPS)
    cfg = training.default_config("td3", "fast")

    def demo_env():
        # the fast configuration's demonstration threshold (2 mm), held for 10 steps
        return training.make_env(args.action, tau_d=cfg.demo_tau_d, config=hold)

    t0 = time.time()
    res = training.train_policy(args.action, "td3", replace(cfg, checkpoint_every=0), args.out,
                                seed=0, total_steps=args.steps, env_factory=demo_env)
    train_s = time.time() - t0
    policy = training.load_policy(res.policy_path)
    table = evaluation.evaluate_policy_thresholds(
        policy, evaluation.evaluation_env_factory(args.action), n_episodes=args.episodes,
        seed=splits.RL_EVALUATION.start, action=args.action)
    print(table.to_string(index=False))
    print(json.dumps({"train_wall_s": round(train_s, 1), "trained_with":
                      training.trained_with(policy.meta), "policy": str(res.policy_path)}))


if __name__ == "__main__":
    main()
