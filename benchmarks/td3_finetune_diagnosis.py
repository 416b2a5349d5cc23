"""Why TD3 fine-tuning collapses the behaviour-cloned actor: a controlled experiment on one
primitive.

One behaviour-cloned starting point (``TD3Config.fast`` demonstrations + BC, checkpointed at
``learning_starts`` with its replay buffer, before any TD3 update) is fine-tuned for the same
number of TD3 gradient updates under each variant, every variant resuming the same checkpoint
with the same seed:

* ``td3``: plain TD3 (Table 4 target noise 0.2 / clip 0.5, no critic warm-up, no BC term);
* ``warmup``: (a) ``--warmup`` critic-only updates before the actor moves;
* ``bc_weight``: (b) TD3+BC with ``--bc-weight``;
* ``small_noise``: (c) target-policy noise ``--target-noise`` (clip 2.5x that);
* ``warmup+bc``: (a) and (b) together.

Each row: success held 10 steps and single-step at 2 cm on held-out seeds
(``splits.RL_EVALUATION``), how far the actor moved from the cloned one on the buffer's states
(mean squared action change), and the critic's preference for the actor's action over the
stored (mostly planner) action, Q(s, pi(s)) - Q(s, a), on the same states. Table 4's defaults
are not changed; the variants are overrides of this experiment only.

    python benchmarks/td3_finetune_diagnosis.py [--action reach] [--updates 2000]
        [--episodes 40] [--demos 60] [--out /tmp/td3_diag]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd
import torch as th

from h2r_pipeline import splits
from h2r_pipeline.robot_imitation import evaluation as E
from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.checkpoints import latest_checkpoint
from h2r_pipeline.robot_imitation.paper_td3 import PaperTD3
from h2r_pipeline.robot_imitation.policy import load_policy
from h2r_pipeline.robot_imitation.rl_configs import TD3Config


def _apply_variant_on_resume(variant: dict) -> None:
    """A resumed TD3 model takes the variant's target noise and critic warm-up (SB3 restores
    both from the saved model; the experiment sets them)."""
    def patched(model, algorithm, config):
        _ORIGINAL_RESTORE(model, algorithm, config)
        model.target_policy_noise = variant.get("target_noise", config.target_noise)
        model.target_noise_clip = variant.get("noise_clip", config.noise_clip)
        model.actor_frozen_until = model._n_updates + variant.get("warmup", 0)

    T.restore_paper_options = patched


def _buffer_states(ckpt: Path, n: int) -> tuple[th.Tensor, th.Tensor]:
    """The first ``n`` stored (normalised) observations and actions of a checkpoint's buffer."""
    import pickle

    with open(ckpt / "replay_buffer.pkl", "rb") as fh:
        buf = pickle.load(fh)
    size = buf.buffer_size if buf.full else buf.pos
    k = min(n, size)
    obs = th.as_tensor(buf.observations[:k, 0], dtype=th.float32)
    act = th.as_tensor(buf.actions[:k, 0], dtype=th.float32)
    return obs, act


def _actor_critic(run: Path):
    ckpt = latest_checkpoint(run)
    model = PaperTD3.load(ckpt / "model.zip", device="cpu")
    return model.policy.actor, model.policy.critic


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--action", default="reach")
    ap.add_argument("--updates", type=int, default=2000, help="TD3 gradient updates per variant")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--demos", type=int, default=60)
    ap.add_argument("--bc-updates", type=int, default=10_000)
    ap.add_argument("--warmup", type=int, default=2000)
    ap.add_argument("--bc-weight", type=float, default=100.0)
    ap.add_argument("--target-noise", type=float, default=0.02)
    ap.add_argument("--variants", nargs="+",
                    default=["td3", "warmup", "bc_weight", "small_noise", "warmup+bc"])
    ap.add_argument("--out", default="/tmp/td3_diag")
    args = ap.parse_args()
    th.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # the starting point: demonstrations + BC, stopped at learning_starts (no TD3 update yet);
    # bc_weight > 0 here only so that the BC labels are kept in the checkpoint for (b); the
    # 50k buffer never fills in this experiment, so it equals the 200k one of ``fast``
    base_cfg = TD3Config.fast(demo_episodes=args.demos, bc_updates=args.bc_updates,
                                dagger_rounds=0, critic_warmup_updates=0, bc_weight=1.0,
                                buffer_size=50_000, checkpoint_every=10 ** 9)
    base = out / "base"
    t0 = time.perf_counter()
    if latest_checkpoint(base) is None:
        T.train_policy(args.action, "td3", base_cfg, base, seed=0,
                       total_steps=base_cfg.learning_starts)
    print(f"base (demos + BC): {time.perf_counter() - t0:.0f} s", flush=True)
    obs, stored = _buffer_states(latest_checkpoint(base), 20_000)
    bc_actor, _ = _actor_critic(base)
    with th.no_grad():
        a_bc = bc_actor(obs)

    variants = {
        "td3": {"bc_weight": 0.0},
        "warmup": {"bc_weight": 0.0, "warmup": args.warmup},
        "bc_weight": {"bc_weight": args.bc_weight},
        "small_noise": {"bc_weight": 0.0, "target_noise": args.target_noise,
                        "noise_clip": 2.5 * args.target_noise},
        "warmup+bc": {"bc_weight": args.bc_weight, "warmup": args.warmup},
    }
    steps = base_cfg.learning_starts + args.updates * base_cfg.train_freq
    evaluate = E.evaluation_env_factory(args.action)
    rows = []

    def score(name: str, run: Path, variant: dict, seconds: float) -> None:
        policy = load_policy(run / "policy")
        table = E.evaluate_policy_thresholds(policy, evaluate, n_episodes=args.episodes,
                                             seed=splits.RL_EVALUATION.start,
                                             thresholds_cm=(1, 2))
        at2 = table[table["threshold_cm"] == 2.0].iloc[0]
        actor, critic = _actor_critic(run)
        with th.no_grad():
            a = actor(obs)
            gap = (critic.q1_forward(obs, a) - critic.q1_forward(obs, stored)).mean()
        meta = json.loads((run / "policy" / "policy.json").read_text())
        rows.append({"variant": name, **{k: v for k, v in variant.items()},
                     "rl_updates": meta.get("rl_updates", 0),
                     "held_2cm": float(at2["success_rate"]),
                     "single_step_2cm": float(at2["single_step_success_rate"]),
                     "actor_drift_mse": float(((a - a_bc) ** 2).mean()),
                     "q_pi_minus_q_stored": float(gap),
                     "mean_abs_joint_action": float(a[:, :6].abs().mean()),
                     "wall_s": round(seconds, 1)})
        print(json.dumps(rows[-1]), flush=True)

    score("bc (start)", base, {}, time.perf_counter() - t0)
    for name in args.variants:
        run = out / name.replace("+", "_")
        if run.exists():
            shutil.rmtree(run)
        shutil.copytree(base, run)
        shutil.rmtree(run / "policy", ignore_errors=True)
        variant = variants[name]
        _apply_variant_on_resume(variant)
        cfg = replace(base_cfg, bc_weight=variant["bc_weight"])
        t1 = time.perf_counter()
        T.train_policy(args.action, "td3", cfg, run, seed=0, total_steps=steps)
        T.restore_paper_options = _ORIGINAL_RESTORE
        score(name, run, variant, time.perf_counter() - t1)
        shutil.rmtree(run / "checkpoints", ignore_errors=True)  # the replay buffer is large

    df = pd.DataFrame(rows)
    df.to_csv(out / "td3_finetune_diagnosis.csv", index=False)
    print(df.to_string(index=False))


_ORIGINAL_RESTORE = T.restore_paper_options

if __name__ == "__main__":
    main()
