"""Throughput of the UR5e suction env with 19 objects, side by side with panda-gym.

Prints env steps/s with random actions including resets, steps/s between resets, resets/s,
and a 10,000-step no-NaN check; with ``--panda-python`` (an interpreter that has panda-gym,
e.g. a throwaway venv: ``python3 -m venv /tmp/pgvenv && /tmp/pgvenv/bin/pip install panda-gym
pybullet==3.2.7``) it measures PandaPickAndPlace-v3 the same way in a subprocess during the
same run and prints the ratios. The authors' env figure (about 35 steps/s including resets on
this kind of machine) is from notes/reference-facts.md, not measured here.

    python benchmarks/env_speed.py [--seconds 10] [--panda-python /tmp/pgvenv/bin/python]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np

import h2r_pipeline.robot_imitation  # noqa: F401  (registers the env)
from h2r_pipeline.robot_imitation import ENV_ID

AUTHORS_STEPS_PER_S = 35.0  # notes/reference-facts.md: the authors' UR5e env, incl. resets

_PANDA_SCRIPT = r"""
import json, sys, time
import gymnasium as gym
import panda_gym  # noqa: F401
seconds = float(sys.argv[1])
env = gym.make("PandaPickAndPlace-v3")
env.reset(seed=0); env.action_space.seed(0)
steps = 0; t0 = time.perf_counter()
while time.perf_counter() - t0 < seconds:
    _, _, term, trunc, _ = env.step(env.action_space.sample()); steps += 1
    if term or trunc:
        env.reset()
incl = steps / (time.perf_counter() - t0)
t0 = time.perf_counter(); n = 0
while time.perf_counter() - t0 < seconds / 2:
    env.reset(); n += 1
resets = n / (time.perf_counter() - t0)
env.reset(); t0 = time.perf_counter(); steps = 0
while time.perf_counter() - t0 < seconds / 2:
    env.step(env.action_space.sample()); steps += 1
print(json.dumps({"steps_per_s": incl, "resets_per_s": resets,
                  "steps_per_s_between_resets": steps / (time.perf_counter() - t0)}))
"""


def measure_ours(seconds: float, n_objects: int = 19) -> dict[str, float]:
    """Steps/s with random actions incl. resets, resets/s, steps/s with no reset."""
    env = gym.make(ENV_ID, task="put", n_objects=n_objects)
    env.reset(seed=0)
    env.action_space.seed(0)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        steps += 1
        if term or trunc:
            env.reset()
    incl = steps / (time.perf_counter() - t0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds / 2:
        env.reset()
        n += 1
    resets = n / (time.perf_counter() - t0)
    # steps between resets: a long episode of small random actions (no termination checks)
    u = env.unwrapped
    u.config = dataclasses.replace(u.config, max_steps=10**9)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds / 2:
        a = np.zeros(7, dtype=np.float32)
        a[:6] = rng.uniform(-0.1, 0.1, 6)
        env.step(a)
        steps += 1
    between = steps / (time.perf_counter() - t0)
    env.close()
    return {"steps_per_s": incl, "resets_per_s": resets, "steps_per_s_between_resets": between}


def nan_check(n_steps: int = 10_000) -> tuple[int, int]:
    """Random steps with resets; returns (steps, episodes) and raises on NaN or exceptions."""
    env = gym.make(ENV_ID, task="put", n_objects=19)
    env.reset(seed=0)
    env.action_space.seed(1)
    episodes = 1
    for _ in range(n_steps):
        obs, reward, term, trunc, _ = env.step(env.action_space.sample())
        if not (np.all(np.isfinite(obs)) and math.isfinite(reward)):
            raise RuntimeError("non-finite observation or reward")
        if term or trunc:
            env.reset()
            episodes += 1
    env.close()
    return n_steps, episodes


def measure_panda(python: str, seconds: float) -> dict[str, float]:
    out = subprocess.run([python, "-c", _PANDA_SCRIPT, str(seconds)], check=True,
                         capture_output=True, text=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--panda-python", default=None,
                    help="interpreter with panda-gym installed (skipped when not given)")
    ap.add_argument("--nan-steps", type=int, default=10_000)
    args = ap.parse_args(argv)

    ours = measure_ours(args.seconds)
    print(f"h2r/UR5eSuction-v0 (19 objects): {ours['steps_per_s']:.0f} steps/s incl. resets, "
          f"{ours['steps_per_s_between_resets']:.0f} steps/s between resets, "
          f"{ours['resets_per_s']:.0f} resets/s")
    print(f"  vs the authors' env (~{AUTHORS_STEPS_PER_S:.0f} steps/s incl. resets, "
          f"reference-facts): {ours['steps_per_s'] / AUTHORS_STEPS_PER_S:.1f}x")
    if args.panda_python:
        panda = measure_panda(args.panda_python, args.seconds)
        print(f"PandaPickAndPlace-v3 (same run): {panda['steps_per_s']:.0f} steps/s incl. "
              f"resets, {panda['steps_per_s_between_resets']:.0f} steps/s between resets, "
              f"{panda['resets_per_s']:.0f} resets/s")
        for key, label in (("steps_per_s", "steps/s incl. resets"),
                           ("steps_per_s_between_resets", "steps/s between resets"),
                           ("resets_per_s", "resets/s")):
            print(f"  ratio ours / panda-gym, {label}: {ours[key] / panda[key]:.2f}")
    else:
        print("panda-gym: skipped (pass --panda-python with an interpreter that has it)")
    if args.nan_steps:
        t0 = time.perf_counter()
        steps, episodes = nan_check(args.nan_steps)
        print(f"no-NaN check: {steps} random steps over {episodes} episodes, no exception, "
              f"no NaN ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
