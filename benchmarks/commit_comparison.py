"""Commit a finished DRL comparison: its cell results, the baselines' policies, evaluations.

    python benchmarks/commit_comparison.py --run-root RUNS [--profile quick] [--workers 2]
    python benchmarks/commit_comparison.py --evaluate-only [--workers 2]

1. Every complete cell of ``--profile`` in the run store (``drl_comparison run``) is copied
   into ``data/drl_comparison/<profile>/`` (tables, held-out episodes, curve, result; no
   checkpoints), where the ``drl_comparison`` asset finds it.
2. The seed-0 policy with demonstrations of each baseline (SAC, DDPG, PPO, Asym-PPO) and action
   becomes the committed ``data/policies/<algorithm>/<action>/`` that ``baseline_policies``
   reuses, with a manifest (command, what ran, seeds, wall-clock, evaluation).
3. Each committed policy (the TD3 ones too) is evaluated as ``policy_evaluation`` evaluates it
   (``splits.RL_EVALUATION``, 100 episodes, held 10 steps) and the episodes are kept in its
   ``evaluation/`` folder under ``evaluation.evaluation_key``, so the demo's Table 7 reads them
   instead of rolling out 20 policies again; any change of weights, scenes or env code misses.

``--evaluate-only`` does step 3 alone, for an edit of the env or evaluation code that leaves
the policies as they are: each manifest keeps its command, and the evaluations under other
keys (stale code) are removed from the ``evaluation/`` folders.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
POLICIES = REPO / "data" / "policies"
EPISODES = 100


def _evaluate(job: tuple[str, str, str | None]) -> str:
    """Evaluate one committed policy into its ``evaluation/`` folder; write its manifest when
    it is a baseline from the comparison."""
    import torch

    from h2r_pipeline import model_store, splits
    from h2r_pipeline.robot_imitation import evaluation as E
    from h2r_pipeline.robot_imitation.policy import load_policy
    from h2r_pipeline.settings import N_OBJECTS
    from h2r_pipeline.storage.atomic import atomic_write_text

    torch.set_num_threads(1)
    action, algorithm, command = job
    d = model_store.committed_policy_dir(action, algorithm, root=POLICIES)
    assert d is not None, (action, algorithm)
    policy = load_policy(d)
    episodes, hit = E.cached_rollouts(policy, action, EPISODES, splits.RL_EVALUATION.start,
                                      N_OBJECTS, [d / E.POLICY_EVALUATION_DIR])
    evaluate_only = command is None
    if evaluate_only:  # the policy stays, its manifest keeps its command
        key = E.evaluation_key(policy.sha256, EPISODES, splits.RL_EVALUATION.start, N_OBJECTS)
        for stale in (d / E.POLICY_EVALUATION_DIR).glob("*.parquet"):
            if stale.stem != key:
                stale.unlink()
        command = json.loads((d / "manifest.json").read_text())["command"]
    # rows named by what ran (``model_store.method_name``: ``asym_ppo (from bc)``), as the
    # manifest and policy.json name it, not by the folder's algorithm
    table = E.threshold_table(episodes, algorithm=model_store.method_name(policy.meta),
                              action=action, checkpoint_sha256=policy.sha256)
    if algorithm != "td3":
        first = splits.RL_EVALUATION.start
        model_store.write_manifest(d, command=command, evaluation=table, extra={
            "trained_with": model_store.trained_with(policy.meta),
            "trained_on": model_store.policy_training_seeds(policy.meta),
            "eval_seeds": f"{first}-{first + EPISODES - 1} (splits.RL_EVALUATION)",
            "eval_episodes": EPISODES,
            "comparison_cell": policy.meta.get("comparison_cell")})
    elif evaluate_only:  # a TD3 manifest holds more (stages, replaces): only its table changes
        doc = json.loads((d / "manifest.json").read_text())
        doc["evaluation"] = table.to_dict("records")
        doc["evaluation_by"] = ("benchmarks/commit_comparison.py --evaluate-only (the policy's "
                                "episodes under the current env code, on this machine)")
        atomic_write_text(d / "manifest.json",
                                      json.dumps(doc, indent=2, default=model_store.json_default))
    at2 = float(table.loc[table["threshold_cm"] == 2.0, "success_rate"].iloc[0])
    return f"{algorithm}/{action}: {'cached' if hit else 'evaluated'}, held at 2 cm {at2:.2f}"


def copy_baseline_policies(run_root: Path, profile: str) -> list[str]:
    """The seed-0 demonstration-prior policy of each baseline and action, into data/policies."""
    from h2r_pipeline.robot_imitation import drl_comparison as dc
    from h2r_pipeline.vocabulary import PRIMITIVES

    prof = dc.comparison_profile(profile)
    copied = []
    from h2r_pipeline.defs.robot import BASELINES

    for algorithm in BASELINES:
        for action in PRIMITIVES:
            cell = dc.Cell(action, algorithm, "demos", prof.seeds[0])
            src = dc.cell_dir(run_root, profile, cell) / f"train-{dc.cell_key(cell, prof)}" / "policy"
            if not (src / "policy.json").is_file():
                raise FileNotFoundError(f"{src}: the comparison has not trained {cell.name} on "
                                        f"{action} yet")
            dst = POLICIES / algorithm / action
            dst.mkdir(parents=True, exist_ok=True)
            meta = json.loads((src / "policy.json").read_text())
            meta["comparison_cell"] = f"{profile}/{action}/{cell.name}"
            shutil.copyfile(src / "actor.pt", dst / "actor.pt")
            (dst / "policy.json").write_text(json.dumps(meta, indent=2))
            copied.append(f"{algorithm}/{action}")
    return copied


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run-root", type=Path, default=None)
    ap.add_argument("--evaluate-only", action="store_true",
                    help="only evaluate the committed policies again (after an env code edit)")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    from h2r_pipeline.robot_imitation import drl_comparison as dc
    from h2r_pipeline.vocabulary import PRIMITIVES

    command: str | None = None
    if not args.evaluate_only:
        if args.run_root is None:
            ap.error("--run-root is required unless --evaluate-only")
        n = dc.commit_results(args.run_root, REPO / "data" / "drl_comparison", args.profile)
        print(f"{n} cells committed to data/drl_comparison/{args.profile}")
        copied = copy_baseline_policies(args.run_root, args.profile)
        print(f"baseline policies: {', '.join(copied)}")
        command = (f"python -m h2r_pipeline.robot_imitation.drl_comparison run --profile "
                   f"{args.profile} (cell <algorithm>-demos-s0), then "
                   f"python benchmarks/commit_comparison.py --profile {args.profile}")
    jobs = [(a, alg, command) for alg in dc.ALGORITHMS for a in PRIMITIVES]
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for line in pool.imap_unordered(_evaluate, jobs):
            print(line, flush=True)
        pool.close()  # see drl_comparison.run_profile: no terminate() of idle workers
        pool.join()
    return 0


if __name__ == "__main__":
    sys.exit(main())
