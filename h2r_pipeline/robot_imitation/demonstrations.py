"""Learning from demonstration before TD3: the expert's episodes (the scripted planner, or
the tip controller of ``experts``), DART, behaviour cloning and DAgger.

* ``collect_planner_demonstrations``: clean episodes of the scripted planner
  (``planner.collect_demonstrations``), raw observations;
* ``planner_rollouts``: episodes labelled with the expert's action at every visited state
  (``experts``; the planner by default), driven by the expert with Gaussian noise on its
  motion entries (DART, Laskey et al. 2017) or by the actor (DAgger, Ross et al. 2011);
* ``add_transitions``: those episodes into an off-policy replay buffer;
* ``behaviour_clone``: the actor fitted to the planner's labels by MSE (the BC warm start);
* ``dagger_round``: one DAgger round, its transitions stored and the actor re-fitted.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from h2r_pipeline.robot_imitation import checkpoints
from h2r_pipeline.robot_imitation.env_factory import EnvFactory, make_env, normalize_with


def collect_planner_demonstrations(action: str, n_episodes: int, seed: int,
                                   env_kwargs: dict[str, Any] | None = None,
                                   env_factory: EnvFactory | None = None
                                   ) -> list[dict[str, np.ndarray]]:
    """Episodes of the scripted planner (``planner.collect_demonstrations``), raw observations.

    Each episode is a dict of arrays obs, action, reward, next_obs, terminated, truncated.
    """
    from h2r_pipeline.robot_imitation import planner

    env = env_factory() if env_factory is not None else make_env(action, **(env_kwargs or {}))
    try:
        episodes = planner.collect_demonstrations(env, n_episodes, seed)
    finally:
        env.close()
    out = []
    for ep in episodes:
        n = len(ep["action"])
        if n == 0:
            continue
        done = np.asarray(ep.get("done", np.zeros(n, bool)), dtype=bool).reshape(n)
        term = np.asarray(ep.get("terminated", done), dtype=bool).reshape(n)
        trunc = np.asarray(ep.get("truncated", done & ~term), dtype=bool).reshape(n)
        out.append({"obs": np.asarray(ep["obs"], np.float32).reshape(n, -1),
                    "next_obs": np.asarray(ep["next_obs"], np.float32).reshape(n, -1),
                    "action": np.clip(np.asarray(ep["action"], np.float32).reshape(n, -1), -1, 1),
                    "reward": np.asarray(ep["reward"], np.float32).reshape(n),
                    "terminated": term, "truncated": trunc})
    if not out:
        raise RuntimeError(f"the planner produced no transitions for {action!r}")
    return out


def planner_rollouts(model: BaseAlgorithm | None, normalizer: dict[str, Any] | None,
                     action: str, n_episodes: int, seed: int,
                     env_kwargs: dict[str, Any] | None = None,
                     env_factory: EnvFactory | None = None, noise: float = 0.0,
                     noise_seed: int = 0, beta: float = 0.0,
                     rng: np.random.Generator | None = None,
                     expert: str = "planner") -> dict[str, np.ndarray]:
    """Episodes in which every visited state is labelled with the expert's action
    (``experts.EXPERTS``: the scripted planner by default, or the tip controller).

    With ``model`` (DAgger, Ross et al. 2011) its deterministic actor drives, except that the
    expert's action is executed with probability ``beta`` at each step; without it the
    expert drives, its motion entries (all but the last, suction) perturbed by Gaussian
    ``noise`` (DART). Returns raw obs/next_obs, the executed actions, rewards,
    terminated/truncated flags, the expert's labels, and per-episode returns and successes.
    """
    from h2r_pipeline.robot_imitation.experts import check_expert, expert_for_episode

    check_expert(expert)

    env = env_factory() if env_factory is not None else make_env(action, **(env_kwargs or {}))
    actor = model.policy.actor if model is not None else None  # type: ignore[attr-defined]
    # a caller collecting in resumable chunks passes one generator through all of them
    rng = rng if rng is not None else np.random.default_rng(noise_seed)
    keys = ("obs", "next_obs", "action", "reward", "terminated", "truncated", "label")
    out: dict[str, list] = {k: [] for k in keys}
    returns, successes = [], []
    try:
        for i in range(n_episodes):
            obs, _ = env.reset(seed=seed + i)
            teacher = expert_for_episode(expert, env)
            total = 0.0
            while True:
                label = teacher(obs)
                if actor is not None and not (beta > 0 and rng.random() < beta):
                    x = th.as_tensor(normalize_with(normalizer, obs[None]), device=model.device)
                    with th.no_grad():
                        a = actor(x).cpu().numpy()[0]
                else:
                    a = np.asarray(label, dtype=np.float32).copy()
                    if noise > 0:  # the joint (or tip) entries, not the suction signal
                        k = len(a) - 1
                        a[:k] = np.clip(a[:k] + rng.normal(0.0, noise, k), -1.0, 1.0)
                nxt, r, term, trunc, info = env.step(a)
                for k, v in zip(keys, (obs, nxt, a, r, term, trunc, label), strict=True):
                    out[k].append(v)
                total += float(r)
                obs = nxt
                if term or trunc:
                    break
            returns.append(total)
            successes.append(bool(info.get("is_success", False)))
    finally:
        env.close()
    batch = {k: np.asarray(v) for k, v in out.items()}
    batch["label"] = np.clip(batch["label"], -1, 1).astype(np.float32)
    batch["action"] = batch["action"].astype(np.float32)
    batch["returns"], batch["successes"] = np.asarray(returns), np.asarray(successes)
    return batch


def merge_rollouts(batches: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Chunks of ``planner_rollouts`` as one batch."""
    return {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}


def add_transitions(model: OffPolicyAlgorithm, obs: np.ndarray, next_obs: np.ndarray,
                    actions: np.ndarray, rewards: np.ndarray, terminated: np.ndarray,
                    truncated: np.ndarray) -> int:
    """Store transitions in the replay buffer (in groups of n_envs, as SB3 expects)."""
    buf = model.replay_buffer
    assert buf is not None
    n_envs = buf.n_envs
    count = (len(obs) // n_envs) * n_envs
    for i in range(0, count, n_envs):
        sl = slice(i, i + n_envs)
        infos = [{"TimeLimit.truncated": bool(t)} for t in truncated[sl]]
        buf.add(obs[sl], next_obs[sl], actions[sl], rewards[sl],
                (terminated[sl] | truncated[sl]).astype(np.float32), infos)
    return count


def cloned_module(model: BaseAlgorithm) -> tuple[th.nn.Module, Callable[[th.Tensor], th.Tensor]]:
    """The module behaviour cloning fits in ``model`` and its deterministic action map.

    TD3 and DDPG: the actor; SAC: the actor's squashed mean; PPO and Asym-PPO: the mean of the
    Gaussian policy (its features extractor, policy net and action head; the value net is not
    in the graph, so it is not moved).
    """
    pol = model.policy
    if isinstance(model, TD3):  # DDPG is SB3's TD3 with one critic and no delay
        return pol.actor, pol.actor  # type: ignore[return-value]
    if isinstance(model, SAC):
        return pol.actor, lambda x: pol.actor(x, deterministic=True)  # type: ignore[operator]
    if isinstance(model, PPO):
        return pol, lambda x: pol.get_distribution(x).distribution.mean  # type: ignore[union-attr]
    raise TypeError(f"behaviour cloning does not know {type(model).__name__}")


def behaviour_clone(model: BaseAlgorithm, obs: np.ndarray, actions: np.ndarray, updates: int,
                    lr: float, seed: int, batch_size: int = 256,
                    progress: checkpoints.BCProgress | None = None) -> float:
    """Fit the policy's deterministic action (``cloned_module``) to demonstration actions by
    MSE with ``updates`` Adam steps on random minibatches; returns the last loss. A TD3/DDPG
    actor target is synchronised after. With ``progress`` the loop resumes from, and saves to,
    its mid-phase checkpoint."""
    module, act = cloned_module(model)
    gen = th.Generator().manual_seed(seed)
    x = th.as_tensor(obs, dtype=th.float32, device=model.device)
    y = th.as_tensor(actions, dtype=th.float32, device=model.device)
    opt = th.optim.Adam(module.parameters(), lr=lr)
    loss = th.tensor(0.0)
    start = progress.restore(module, opt, gen) if progress is not None else 0
    for done in range(start + 1, updates + 1):
        b = th.randint(0, len(x), (min(batch_size, len(x)),), generator=gen)
        loss = th.nn.functional.mse_loss(act(x[b]), y[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if progress is not None:
            progress.after_update(done, module, opt, gen)
    target = getattr(model.policy, "actor_target", None)
    if target is not None:
        target.load_state_dict(model.policy.actor.state_dict())  # type: ignore[attr-defined]
    return float(loss.item())


def stack_demonstrations(demos: list[dict[str, np.ndarray]], normalizer: dict[str, Any] | None
                         ) -> dict[str, np.ndarray]:
    """The episodes of ``demos`` as one batch: normalised obs/next_obs, the executed actions,
    the planner's labels (the executed action where there is none), rewards and flags."""
    return {
        "obs": normalize_with(normalizer, np.concatenate([d["obs"] for d in demos])),
        "next_obs": normalize_with(normalizer, np.concatenate([d["next_obs"] for d in demos])),
        "action": np.concatenate([d["action"] for d in demos]).astype(np.float32),
        "label": np.concatenate([d.get("label", d["action"]) for d in demos]).astype(np.float32),
        "reward": np.concatenate([d["reward"] for d in demos]).astype(np.float32),
        "terminated": np.concatenate([d["terminated"] for d in demos]).astype(bool),
        "truncated": np.concatenate([d["truncated"] for d in demos]).astype(bool)}


def dagger_round(model: OffPolicyAlgorithm, normalizer: dict[str, Any] | None, action: str,
                 obs: np.ndarray, labels: np.ndarray, *, round_index: int, episodes: int,
                 seed: int, first_scene: int, beta: float, refit_updates: int, lr: float,
                 env_kwargs: dict[str, Any], env_factory: EnvFactory | None,
                 expert: str = "planner"
                 ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """DAgger round ``round_index``: the actor drives ``episodes`` episodes from scene
    ``first_scene`` (the expert's action executed with probability ``beta``), the expert
    labels the visited states, the transitions enter the buffer and the actor is re-fitted on
    all labels so far. Returns the round's batch and the grown (obs, labels)."""
    k = round_index
    batch = planner_rollouts(model, normalizer, action, episodes, first_scene,
                             env_kwargs, env_factory, noise_seed=seed + 1 + k, beta=beta,
                             expert=expert)
    b_obs = normalize_with(normalizer, batch["obs"])
    add_transitions(model, b_obs, normalize_with(normalizer, batch["next_obs"]),
                    batch["action"], batch["reward"], batch["terminated"], batch["truncated"])
    obs = np.concatenate([obs, b_obs])
    labels = np.concatenate([labels, batch["label"]])
    behaviour_clone(model, obs, labels, refit_updates, lr, seed + k + 1)
    return batch, obs, labels
