"""Success table of the scripted IK executor: 100 seeded episodes per task, 19 objects.

The executor acts in the policy's 7-D action space, so this table shows that every task is
solvable within T_max = 100 steps and that success detection works (bar: >= 95% at 2 cm).

    python benchmarks/planner_success.py [--episodes 100] [--thresholds 0.02] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

import gymnasium as gym
import numpy as np

import h2r_pipeline.robot_imitation  # noqa: F401  (registers the env)
from h2r_pipeline.robot_imitation import ENV_ID
from h2r_pipeline.robot_imitation.planner import run_planner_episode

TASKS = ("reach", "pick", "move", "put")


def run(task: str, episodes: int, tau_d: float, seed: int, n_objects: int) -> dict:
    env = gym.make(ENV_ID, task=task, n_objects=n_objects, tau_d=tau_d)
    results = [run_planner_episode(env, seed + i) for i in range(episodes)]
    env.close()
    return {
        "success": float(np.mean([r["is_success"] for r in results])),
        "steps": float(np.mean([r["steps"] for r in results])),
        "max_steps": int(max(r["steps"] for r in results)),
        "reasons": Counter(r["termination_reason"] for r in results),
        "failures": [(r["seed"], r["termination_reason"], r["target"], r["place"])
                     for r in results if not r["is_success"]],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.02])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-objects", type=int, default=19)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    print(f"scripted executor, {args.episodes} seeded episodes per task, "
          f"{args.n_objects} objects")
    print("| task  | tau_d | success | mean steps | max steps | endings |")
    print("|-------|-------|---------|------------|-----------|---------|")
    worst = 1.0
    for tau in args.thresholds:
        for task in TASKS:
            r = run(task, args.episodes, tau, args.seed, args.n_objects)
            worst = min(worst, r["success"]) if tau == 0.02 else worst
            endings = ", ".join(f"{k} {v}" for k, v in sorted(r["reasons"].items()))
            print(f"| {task:5s} | {tau * 100:.0f} cm  | {r['success'] * 100:6.1f}% | "
                  f"{r['steps']:10.1f} | {r['max_steps']:9d} | {endings} |")
            for f in r["failures"]:
                print(f"    failed: seed {f[0]} ({f[1]}), {f[2]} -> {f[3]}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    if 0.02 in args.thresholds:
        print(f"lowest success at 2 cm: {worst * 100:.1f}% (bar: 95%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
