"""A fine-tuned policy beside the cloned actor it started from, on the same held-out scenes.

Evaluates each policy folder given (``--policy ACTION=DIR``, repeatable; the start is read
from the fine-tuned policy's ``init_policy``, or given as ``--start ACTION=DIR``) with Table
7's rule (success held 10 steps, 19 objects) on scenes ``--eval-seed`` .. + ``--episodes``
(default: ``splits.RL_EVALUATION``, never a training seed), and prints success at 1-4 cm with
Wilson intervals, start and fine-tuned side by side. ``--json`` writes the rows. A committed
policy's episodes come from its ``evaluation/`` folder when they were rolled out under the
same code (``evaluation.evaluation_key``), and are written there otherwise.

    python benchmarks/finetune_vs_bc.py --policy reach=/tmp/ft_reach/policy --episodes 100
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from h2r_pipeline.model_store import policy_training_seeds
from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.splits import RL_EVALUATION, seed_overlaps


def evaluate(path: str, action: str, episodes: int, seed: int) -> list[dict]:
    """Table-7 rows of one policy on scenes seed .. seed + episodes - 1 (refused if any of
    them trained it)."""
    policy = load_policy(path)
    overlap = seed_overlaps((seed, seed + episodes), policy_training_seeds(policy.meta))
    if overlap:
        raise SystemExit(f"{path}: evaluation scenes overlap its training seeds: {overlap}")
    from h2r_pipeline.settings import N_OBJECTS

    t0 = time.perf_counter()
    cache = Path(path) / E.POLICY_EVALUATION_DIR
    if cache.is_dir():  # a committed policy: its episodes under this code, if rolled out
        eps, _ = E.cached_rollouts(policy, action, episodes, seed, N_OBJECTS, [cache])
    else:
        eps = E.rollout_episodes(policy, E.policy_env_factory(policy, action), episodes, seed)
    table = E.threshold_table(eps, algorithm=policy.algorithm, action=action,
                              checkpoint_sha256=policy.sha256)
    EPISODES[str(path)] = (policy.sha256, eps)
    rows = table.to_dict("records")
    for r in rows:
        r.update(policy=str(path), eval_seconds=round(time.perf_counter() - t0, 1),
                 trained_with=policy.meta.get("trained_with"),
                 rl_updates=policy.meta.get("rl_updates"))
    return rows


#: policy path -> (sha256, evaluation episodes) of this run, kept for a committed policy
EPISODES: dict[str, tuple[str, object]] = {}


def keep_episodes(path: str, dest: Path, episodes: int, seed: int) -> None:
    """Store the episodes just rolled out for ``path`` as the committed policy folder
    ``dest``'s evaluation (``evaluation/<evaluation_key>.parquet``, the cache Table 7 reads),
    replacing the evaluations of the weights it had before."""
    from h2r_pipeline.settings import N_OBJECTS
    from h2r_pipeline.storage.atomic import atomic_write_with

    sha, eps = EPISODES[str(path)]
    folder = dest / E.POLICY_EVALUATION_DIR
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("*.parquet"):
        old.unlink()
    key = E.evaluation_key(sha, episodes, seed, N_OBJECTS)
    atomic_write_with(folder / f"{key}.parquet", lambda p: eps.to_parquet(p, index=False))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", action="append", default=[], metavar="ACTION=DIR")
    ap.add_argument("--start", action="append", default=[], metavar="ACTION=DIR")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--eval-seed", type=int, default=RL_EVALUATION.start)
    ap.add_argument("--json", default=None)
    ap.add_argument("--commit", action="append", default=[], metavar="ACTION",
                    help="if the fine-tuned policy beats its start at 2 cm (and the policy "
                         "committed now, measured on the same scenes): move the start to "
                         "data/policies/<action>/bc_start and commit the fine-tuned one in its "
                         "place with a manifest (needs --made-by)")
    ap.add_argument("--below-start", action="store_true",
                    help="commit even when the fine-tuned policy does not beat its start (it "
                         "must still beat the committed policy); the manifest's "
                         "'versus_start' then says by how much it trails or ties the start")
    ap.add_argument("--made-by", default=None, help="the command that trained the policies")
    args = ap.parse_args()
    tuned = dict(item.split("=", 1) for item in args.policy)
    starts = dict(item.split("=", 1) for item in args.start)
    for action, path in tuned.items():
        if action not in starts:
            meta = json.loads((Path(path) / "policy.json").read_text())
            starts[action] = meta["init_policy"]["path"]
    out = []
    for action in sorted(set(tuned) | set(starts)):
        for role, paths in (("start", starts), ("fine-tuned", tuned)):
            if action in paths:
                for r in evaluate(paths[action], action, args.episodes, args.eval_seed):
                    out.append({"role": role, **r})
    print(f"success held 10 steps, scenes {args.eval_seed}..{args.eval_seed + args.episodes - 1}")
    print(f"{'action':6} {'role':10} {'algorithm':24} " + " ".join(f"{t}cm".rjust(17) for t in
                                                                 (1, 2, 3, 4)))
    for action in sorted({r["action"] for r in out}):
        for role in ("start", "fine-tuned"):
            rows = [r for r in out if r["action"] == action and r["role"] == role]
            if rows:
                cells = " ".join(f"{r['success_rate']:.2f} [{r['wilson_low']:.2f},"
                                 f"{r['wilson_high']:.2f}]" for r in rows)
                print(f"{action:6} {role:10} {rows[0]['algorithm']:24} {cells}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str))
    for action in args.commit:
        commit(action, tuned[action], starts[action], out, args)


def committed_success_at_2cm(dest: Path, episodes: int, seed: int) -> float | None:
    """The committed policy's success at 2 cm from its manifest, when it was measured on
    the same scenes (None: no manifest or other scenes)."""
    try:
        doc = json.loads((dest / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if doc.get("eval_seed") != seed or doc.get("eval_episodes") != episodes:
        return None
    return next((float(r["success_rate"]) for r in doc.get("evaluation", [])
                 if float(r.get("threshold_cm", 0)) == 2.0), None)


def training_env(meta: dict) -> str:
    """The fine-tuning env of a policy in words: its ``env_kwargs`` (the learnable variant's
    goal reward without ending on success, an action mode, a training reward), and where it
    is evaluated."""
    from h2r_pipeline.robot_imitation.env import interface_kwargs

    kw = meta.get("env_kwargs") or {}
    where = interface_kwargs(kw)
    return (f"env_kwargs {json.dumps(kw, sort_keys=True)}; evaluated in the paper's env and "
            f"reward" + (f" with its interface {json.dumps(where, sort_keys=True)}"
                         if where else ""))


def commit(action: str, tuned: str, start: str, rows: list[dict], args) -> None:
    """Put the fine-tuned policy in ``data/policies/<action>`` when it beats its start at
    2 cm on the same scenes; the start moves to ``bc_start/`` beside it."""
    import shlex
    import shutil
    import sys

    from h2r_pipeline import model_store
    from h2r_pipeline.settings import REPO_ROOT

    at2 = {r["role"]: r for r in rows if r["action"] == action and r["threshold_cm"] == 2.0}
    tuned_rate, start_rate = at2["fine-tuned"]["success_rate"], at2["start"]["success_rate"]
    if tuned_rate <= start_rate and not getattr(args, "below_start", False):
        print(f"{action}: fine-tuned {tuned_rate:.2f} does not beat its "
              f"start {start_rate:.2f}: not committed")
        return
    versus = (f"beats its start: {tuned_rate:.2f} against {start_rate:.2f} at 2 cm"
              if tuned_rate > start_rate else
              f"{'ties' if tuned_rate == start_rate else 'trails'} its start: {tuned_rate:.2f} "
              f"against {start_rate:.2f} at 2 cm (committed with --below-start)")
    dest = REPO_ROOT / "data" / "policies" / action
    keep = dest / "bc_start"
    committed = committed_success_at_2cm(dest, args.episodes, args.eval_seed)
    if committed is not None and at2["fine-tuned"]["success_rate"] <= committed:
        print(f"{action}: fine-tuned {at2['fine-tuned']['success_rate']:.2f} beats its start "
              f"but not the committed policy ({committed:.2f} on the same scenes): not committed")
        return
    if Path(start).resolve() == dest.resolve():
        keep.mkdir(exist_ok=True)
        for name in ("actor.pt", "policy.json", "manifest.json", "training_curve.png",
                     "evaluation"):
            if (dest / name).exists():
                shutil.move(str(dest / name), str(keep / name))
    if Path(start).resolve() == keep.resolve() or Path(start).resolve() == dest.resolve():
        keep_episodes(start, keep, args.episodes, args.eval_seed)  # the start, same code
    for name in ("actor.pt", "policy.json"):
        shutil.copyfile(Path(tuned) / name, dest / name)
    keep_episodes(tuned, dest, args.episodes, args.eval_seed)
    meta = json.loads((dest / "policy.json").read_text())
    meta["init_policy"]["path"] = str(keep.relative_to(REPO_ROOT))  # where the start now is
    (dest / "policy.json").write_text(json.dumps(meta, indent=2))
    curve = next((c for c in (Path(tuned) / "curve.csv", Path(tuned).parent / "curve.csv")
                  if c.exists()), None)
    if curve is not None:
        from h2r_pipeline.robot_imitation.training_curve import read_curve

        # a stage of a longer run: its curve up to the committed policy's own steps
        steps = int(meta.get("steps") or 0)
        points = [r for r in read_curve(curve) if not steps or r["steps"] <= steps]
        E.plot_training_curves({meta["algorithm"]: points}, dest / "training_curve.png",
                               title=f"{action} fine-tuning (first {steps} steps)" if steps
                               else f"{action} fine-tuning")
    mine = [r for r in rows if r["action"] == action and r["role"] == "fine-tuned"]
    model_store.write_manifest(dest, command=args.made_by or "unknown", evaluation=[
        {k: v for k, v in r.items() if k not in ("role", "policy")} for r in mine], extra={
        "evaluation_command": "python " + " ".join(shlex.quote(a) for a in sys.argv),
        "eval_seed": args.eval_seed, "eval_episodes": args.episodes, "n_objects": 19,
        "success_definition": "within the threshold for 10 consecutive steps with the "
                              "sub-goals complete (Table 7's rule, the paper's env)",
        "start": {"path": str(keep.relative_to(REPO_ROOT)), "evaluation": [
            {k: v for k, v in r.items() if k not in ("role", "policy")}
            for r in rows if r["action"] == action and r["role"] == "start"]},
        "training_env": training_env(meta), "versus_start": versus})
    print(f"{action}: committed the fine-tuned policy to {dest} (start kept in {keep})")


if __name__ == "__main__":
    main()
