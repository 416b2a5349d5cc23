"""Time to success of a primitive: wall-clock, CPU time and steps until each threshold's bar.

Trains in stages (each stage resumes the previous checkpoint), evaluates the policy after each
stage on seeded episodes with 19 objects (each stage's policy kept as ``OUT/policy_<steps>``),
and prints success at 1-4 cm per stage with the training wall-clock, CPU seconds, steps and
the machine load. The bar of the issue: reach >= 95 % at 2 cm within 20 minutes; pick, move,
put >= 90 % within 2 hours.

    python benchmarks/rl_time_to_success.py --action reach --config fast \
        --stages 2000,10000,30000 --episodes 100 --out /tmp/rl_reach
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

from h2r_pipeline import model_store
from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation import rl_configs, training
from h2r_pipeline.robot_imitation.env import ENV_VARIANTS, interface_kwargs
from h2r_pipeline.robot_imitation.observations import OBSERVATIONS
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.robot_imitation.training_curve import read_curve
from h2r_pipeline.robot_imitation.training_rewards import TRAINING_REWARDS
from h2r_pipeline.settings import N_OBJECTS

BAR = {"reach": 0.95, "pick": 0.90, "move": 0.90, "put": 0.90}
BUDGET_S = {"reach": 20 * 60, "pick": 2 * 3600, "move": 2 * 3600, "put": 2 * 3600}


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--action", default="reach", choices=list(BAR))
    ap.add_argument("--algorithm", default="td3", choices=list(rl_configs.ALGORITHMS))
    ap.add_argument("--config", default="fast", help="TD3 configuration: paper, authors, fast")
    ap.add_argument("--stages", default="2000,10000,30000", help="cumulative training steps")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-seed", type=int, default=100_000)
    ap.add_argument("--out", default="/tmp/rl_time_to_success")
    ap.add_argument("--commit-to", default=None,
                    help="copy the final policy here (e.g. data/policies/reach) with a manifest")
    ap.add_argument("--evaluate-policy", default=None,
                    help="skip training: evaluate this policy folder (and commit it with "
                         "--commit-to; --made-by names the command that trained it)")
    ap.add_argument("--made-by", default=None)
    ap.add_argument("--selection", default=None,
                    help="with --evaluate-policy: how this policy (stage) was chosen, recorded "
                         "in the manifest (text, or @FILE to read it from a file)")
    ap.add_argument("--also-eval-seed", type=int, action="append", default=[],
                    help="with --evaluate-policy: also evaluate on --episodes scenes from this "
                         "seed (a second held-out set) and record it in the manifest; "
                         "repeatable")
    ap.add_argument("--env", default="paper", choices=list(ENV_VARIANTS),
                    help="training env: the paper's; 'learnable': env.LEARNABLE_ENV_KWARGS "
                         "(goal reward, success does not end the episode); "
                         "'learnable_cartesian': also Cartesian tip actions. Evaluation is the "
                         "paper's success rule (held 10 steps) in the policy's action mode")
    ap.add_argument("--observation", default="paper", choices=list(OBSERVATIONS),
                    help="observation option (observations.py): the paper's 37-d state, or "
                         "it with the hold progress appended (the residual and critics read "
                         "it; a fine-tuned actor's base still reads the 37 entries), or "
                         "'paper+goal': it with the squashed tip-to-goal vector appended")
    ap.add_argument("--training-reward", default="env", choices=list(TRAINING_REWARDS),
                    help="training-only reward (training_rewards.py): the env's own, or "
                         "'dense_goal' (steeper distance terms, contact and success bonuses), "
                         "'progress_goal' (progress toward the goal, bonuses, failure penalty), "
                         "'progress_smooth' (it with a penalty on action changes), "
                         "'progress_funnel' (progress toward a funnel above the target), "
                         "'progress_funnel_touch' (it, bonuses only while not held), "
                         "'progress_funnel_touch_settle' (it plus a bonus growing with the "
                         "steps held within 2 cm), "
                         "'goal_held_bonus' (the env's reward plus a bonus on every step of "
                         "the held state, 10 steps within 2 cm); "
                         "evaluation is unchanged")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a configuration field, e.g. --set dagger_rounds=1 (repeatable)")
    return ap.parse_args()


def main() -> None:
    args = parse_args()
    if args.evaluate_policy:
        evaluate_and_commit(args)
        return
    config = (rl_configs.default_config(args.algorithm, args.config) if args.algorithm == "td3"
              else rl_configs.default_config(args.algorithm))
    config = with_overrides(config, args.set)
    out = Path(args.out)
    rows, table, res = [], None, None
    for steps in [int(s) for s in args.stages.split(",")]:
        res = training.train_policy(args.action, args.algorithm, config, out, seed=args.seed,
                                    total_steps=steps, env_kwargs=env_kwargs(args),
                                    progress=lambda d: print("  progress", json.dumps(d),
                                                             flush=True))
        keep_stage_policy(res, out)
        row, table = evaluate_stage(args, res)
        rows.append(row)
        print(json.dumps(row), flush=True)
        table.to_csv(out / f"evaluation_{steps}.csv", index=False)
    print_summary(args, rows)
    (out / "time_to_success.json").write_text(json.dumps(rows, indent=2))
    if args.commit_to and table is not None:
        commit_policy(args, res, table, rows)


def keep_stage_policy(res: training.TrainResult, out: Path) -> Path:
    """Copy a stage's policy to ``out/policy_<steps>``: the next stage overwrites ``policy/``,
    and the stage a selection rule picks must still be there to evaluate and commit
    (``benchmarks/stage_success.py`` reads these folders)."""
    dest = out / f"policy_{res.steps}"
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(res.policy_path, dest)
    return dest


def env_kwargs(args: argparse.Namespace) -> dict:
    """The training env's options of ``--env``."""
    kwargs = dict(ENV_VARIANTS[args.env])
    if args.observation != "paper":
        kwargs["observation"] = args.observation
    if args.training_reward != "env":
        kwargs["training_reward"] = args.training_reward
    return kwargs


def evaluation_factory(action: str, policy_dir: Path):
    """The held-out evaluation env of a policy: the paper's env and success rule, rebuilt with
    the options its interface needs (``env.interface_kwargs`` of its training env)."""
    meta = json.loads((Path(policy_dir) / "policy.json").read_text())
    return E.evaluation_env_factory(action, **interface_kwargs(meta.get("env_kwargs")))


def evaluate_stage(args: argparse.Namespace, res: training.TrainResult):
    """(row, Table-7 table) of one training stage: its times and success per threshold."""
    meta = json.loads((res.policy_path / "policy.json").read_text())
    t0 = time.perf_counter()
    policy = load_policy(res.policy_path)
    table, episodes = E.evaluate_policy_thresholds(
        policy, evaluation_factory(args.action, res.policy_path), n_episodes=args.episodes,
        seed=args.eval_seed, return_episodes=True)
    row = {"steps": res.steps, "train_wall_s": round(meta["seconds"], 1),
           "train_cpu_s": round(meta["cpu_seconds"], 1),
           "eval_wall_s": round(time.perf_counter() - t0, 1),
           "load_1min": round(os.getloadavg()[0], 2),
           **{f"success_{int(r.threshold_cm)}cm": r.success_rate for r in table.itertuples()},
           "wilson_2cm": [round(table.iloc[1].wilson_low, 3),
                          round(table.iloc[1].wilson_high, 3)],
           "avg_return_2cm": round(table.iloc[1].avg_discounted_return, 3),
           **failure_summary(episodes)}
    return row, table


def print_summary(args: argparse.Namespace, rows: list[dict]) -> None:
    """Success per threshold per stage, and the time to the bar at each threshold."""
    bar, budget = BAR[args.action], BUDGET_S[args.action]
    print(f"\n{args.action} {args.algorithm}/{args.config}: bar {bar:.0%} within {budget} s")
    print(f"{'steps':>8} {'wall s':>8} {'cpu s':>8} {'load':>5} "
          + " ".join(f"{t}cm".rjust(6) for t in (1, 2, 3, 4)))
    for r in rows:
        print(f"{r['steps']:>8} {r['train_wall_s']:>8} {r['train_cpu_s']:>8} {r['load_1min']:>5} "
              + " ".join(f"{r[f'success_{t}cm']:6.2f}" for t in (1, 2, 3, 4)))
    for t in (1, 2, 3, 4):
        hit = next((r for r in rows if r[f"success_{t}cm"] >= bar), None)
        what = (f"{hit['steps']} steps, {hit['train_wall_s']} s wall, {hit['train_cpu_s']} s CPU"
                if hit else "not reached")
        print(f"time to {bar:.0%} at {t} cm: {what}")


def commit_policy(args: argparse.Namespace, res: training.TrainResult, table, rows) -> None:
    """Copy the final policy to ``--commit-to`` with its curve picture and manifest."""
    dest = Path(args.commit_to)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("actor.pt", "policy.json"):
        shutil.copyfile(res.policy_path / name, dest / name)
    curve = read_curve(res.curve_path)
    E.plot_training_curves({args.algorithm: curve}, dest / "training_curve.png",
                           title=f"{args.action} ({args.config})")
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    model_store.write_manifest(dest, command=command, evaluation=table,
                               extra={"stages": rows, "eval_seed": args.eval_seed,
                                      "eval_episodes": args.episodes, "n_objects": N_OBJECTS,
                                      "machine": f"{os.cpu_count()} CPUs, shared; load in "
                                                 "stages"})
    print(f"committed policy to {dest}")


def with_overrides(config, items: list[str]):
    """``config`` with ``FIELD=VALUE`` overrides (values parsed as JSON, else kept as text)."""
    names = {f.name: f for f in fields(config)}
    changes = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or key not in names:
            raise SystemExit(f"--set {item!r}: expected FIELD=VALUE with FIELD one of "
                             f"{', '.join(sorted(names))}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        changes[key] = tuple(value) if isinstance(value, list) else value
    return replace(config, **changes) if changes else config


def failure_summary(episodes) -> dict:
    """How the evaluation episodes ended, and how close the 2 cm failures came (best error)."""
    failed = episodes[~episodes["success_2cm"]]
    best = failed["best_distance"].replace(float("inf"), float("nan")).dropna()
    return {"endings": {str(k): int(v) for k, v in
                        episodes["termination_reason"].value_counts().items()},
            "failed_2cm": len(failed), "failed_never_done_subgoals": int(len(failed) - len(best)),
            "failed_best_error_cm": [round(float(v) * 100, 1) for v in sorted(best)]}


def evaluate_and_commit(args: argparse.Namespace) -> None:
    """Evaluate a trained policy on ``--episodes`` seeded episodes and optionally commit it."""
    src = Path(args.evaluate_policy)
    policy = load_policy(src)
    t0 = time.perf_counter()
    table, episodes = E.evaluate_policy_thresholds(
        policy, evaluation_factory(args.action, src), n_episodes=args.episodes,
        seed=args.eval_seed, return_episodes=True)
    print(table.to_string(index=False))
    print(json.dumps(failure_summary(episodes)))
    print(f"evaluation: {time.perf_counter() - t0:.1f} s, load {os.getloadavg()[0]:.2f}")
    others = [other_evaluation(args, policy, src, seed) for seed in args.also_eval_seed]
    if not args.commit_to:
        return
    dest = Path(args.commit_to)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("actor.pt", "policy.json"):
        shutil.copyfile(src / name, dest / name)
    if (src / "curve.csv").exists():
        E.plot_training_curves({policy.algorithm: read_curve(src / "curve.csv")},
                               dest / "training_curve.png", title=f"{args.action}")
    model_store.write_manifest(
        dest, command=args.made_by or "unknown", evaluation=table,
        extra={"evaluation_command": "python " + " ".join(shlex.quote(a) for a in sys.argv),
               "eval_seed": args.eval_seed, "eval_episodes": args.episodes,
               "eval_seeds": seed_range(args.eval_seed, args.episodes),
               **failure_summary(episodes), "other_evaluations": others,
               **({"selection": selection_text(args.selection)} if args.selection else {}),
               "n_objects": N_OBJECTS, "success_definition": (
                   "all sub-goals done (reach: cup touches the target; others: "
                   "target held by suction) and task error <= threshold"),
               "machine": f"{os.cpu_count()} CPUs shared with other jobs"})
    print(f"committed policy to {dest}")


def seed_range(seed: int, episodes: int) -> str:
    """The scenes of an evaluation, as ``first..last``."""
    return f"{seed}..{seed + episodes - 1}"


def selection_text(selection: str) -> str:
    """``--selection``: the text itself, or the contents of the file after ``@``."""
    return Path(selection[1:]).read_text().strip() if selection.startswith("@") else selection


def other_evaluation(args: argparse.Namespace, policy, src: Path, seed: int) -> dict:
    """One more evaluation of the policy on ``--episodes`` scenes from ``seed`` (a second
    held-out set): its table rows and how its episodes ended, for the manifest."""
    t0 = time.perf_counter()
    table, episodes = E.evaluate_policy_thresholds(
        policy, evaluation_factory(args.action, src), n_episodes=args.episodes, seed=seed,
        return_episodes=True)
    print(f"also on seeds {seed_range(seed, args.episodes)}:")
    print(table.to_string(index=False))
    summary = failure_summary(episodes)
    print(json.dumps(summary))
    print(f"evaluation: {time.perf_counter() - t0:.1f} s, load {os.getloadavg()[0]:.2f}")
    return {"eval_seed": seed, "eval_seeds": seed_range(seed, args.episodes),
            "eval_episodes": args.episodes, "evaluation": table.to_dict("records"), **summary}


if __name__ == "__main__":
    main()
