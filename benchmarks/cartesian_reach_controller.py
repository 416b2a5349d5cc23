"""What a hand-written controller on the observation achieves at reach in the Cartesian action
mode, and how far the real tip strays from the commanded one: the ceiling and the obstacle a
learner from scratch faces in ``learnable_cartesian``.

The controller (``experts.tip_controller``, also the expert a reach clone learns from) reads
only the policy's observation: the tip-to-goal vector is
p_eo + p_og (entries 14-16 and 21-23, in table sizes), so a = clip(gain * (p_g - p_e) / 2 cm),
aiming ``--hover`` above the target's top until the tip is within 1.5 cm of it in x-y or
touching it, and never pushing down while touching. Success is Table 7's (held 10 steps at
2 cm, evaluation's env with the Cartesian action mode) on the held-out scenes.

    python benchmarks/cartesian_reach_controller.py --gain 0.3 --hover 0.05 --episodes 20
    python benchmarks/cartesian_reach_controller.py --gain 1 --hover 0 --reference measured

With ``--action pick|move|put`` it runs ``experts.carry_controller`` instead (the expert of
the Cartesian clones of those tasks; default gain 0.5):

    python benchmarks/cartesian_reach_controller.py --action put --reference measured \
        --episodes 100
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from h2r_pipeline.robot_imitation import cartesian_control as cc
from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation.experts import (
    CARRY_GAIN,
    TIP_GAIN,
    carry_controller,
    tip_controller,
)
from h2r_pipeline.splits import RL_EVALUATION


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--action", default="reach", choices=["reach", "pick", "move", "put"])
    ap.add_argument("--gain", type=float, default=None,
                    help=f"default {TIP_GAIN} for reach, {CARRY_GAIN} for the others")
    ap.add_argument("--hover", type=float, default=0.05, help="m above the target (0: none)")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--eval-seed", type=int, default=RL_EVALUATION.start)
    ap.add_argument("--reference", default="commanded", choices=list(cc.CARTESIAN_REFERENCES),
                    help="where a tip step starts (EnvConfig.cartesian_reference)")
    args = ap.parse_args()
    if args.action == "reach":
        args.gain = TIP_GAIN if args.gain is None else args.gain
        act = tip_controller(args.gain, args.hover)
    else:
        args.gain = CARRY_GAIN if args.gain is None else args.gain
        act = carry_controller(args.gain, args.hover)
    env = E.evaluation_env_factory(args.action, action_mode="cartesian",
                                   cartesian_reference=args.reference)()
    errors: list[float] = []

    def tracked(obs: np.ndarray) -> np.ndarray:
        u = env.unwrapped
        if u.steps:
            errors.append(float(np.linalg.norm(cc.commanded_tip(u.joint_targets)
                                               - u.robot.tip_pose()[0])))
        return act(obs)

    t0 = time.perf_counter()
    table, episodes = E.evaluate_policy_thresholds(
        tracked, lambda: env, n_episodes=args.episodes, seed=args.eval_seed,
        algorithm=f"controller gain {args.gain} hover {args.hover} {args.reference}",
        action=args.action,
        return_episodes=True)
    print(table[["algorithm", "threshold_cm", "success_rate", "wilson_low",
                 "wilson_high"]].to_string(index=False))
    print("endings", episodes["termination_reason"].value_counts().to_dict(),
          f"mean episode {episodes['steps'].mean():.1f} steps")
    e = np.array(errors) * 100
    print(f"real tip vs commanded tip (cm): median {np.median(e):.1f}, 90th percentile "
          f"{np.percentile(e, 90):.1f}, max {e.max():.1f}; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
