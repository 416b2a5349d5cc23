"""Pipes entry point for RL training on Ray: one primitive, one Ray actor per seed.

Runs as the entrypoint of a Ray job (``python -m h2r_pipeline.scaleout.rl_job``) that
``ray_training.ray_trained_policy`` submits through ``PipesRayJobClient``. The training request
arrives as Pipes extras; each seed trains in its own actor (``train_policy``, Sec. 3.3), which
asks for a GPU when the cluster has one, reloads its saved policy and evaluates it in the env.
The driver writes one row per seed to ``seeds.json`` and reports the best seed to Dagster.

Actors are started in waves no larger than the free CPUs allow: Ray queues a task silently
when actors hold every CPU, so a request the cluster can never hold fails with a message, and
one that waits for busy CPUs gives up after ``timeout_s``, instead of hanging.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from h2r_pipeline.settings import N_OBJECTS
from h2r_pipeline.splits import RL_SEED_SELECTION

SEEDS_FILE = "seeds.json"


@dataclass(frozen=True)
class TrainingRequest:
    """Everything one training job needs; sent as Pipes extras (JSON)."""

    #: robot primitive (env task): reach, pick, move or put
    action: str
    #: folder under the shared data root where every seed writes ``seed_<k>/``
    out_dir: str
    algorithm: str = "td3"
    #: named configuration of ``rl_configs.default_config`` ("paper": Table 4)
    config_name: str = "paper"
    #: field overrides of that configuration (lists become tuples)
    config_overrides: dict[str, Any] = field(default_factory=dict)
    total_steps: int = 10_000
    seeds: tuple[int, ...] = (0,)
    #: keyword arguments of the env (n_objects, max_steps, tau_d, ...)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_episodes: int = 5
    #: best-seed selection scenes (``splits.RL_SEED_SELECTION``, apart from Table 7's)
    eval_seed: int = RL_SEED_SELECTION.start
    cpus_per_seed: float = 1.0
    #: GPUs per actor; None asks for one when the cluster has any
    gpus_per_seed: float | None = None
    #: the driver gives up on a wave of actors after this long
    timeout_s: float = 3600.0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingRequest:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"training request: unknown fields {', '.join(unknown)}")
        kw = dict(d)
        kw["seeds"] = tuple(int(s) for s in kw.get("seeds", (0,)))
        req = cls(**kw)
        if not req.seeds:
            raise ValueError("training request: no seeds")
        if req.total_steps <= 0:
            raise ValueError(f"training request: total_steps must be positive, got "
                             f"{req.total_steps}")
        return req


def build_config(request: TrainingRequest, device: str = "cpu"):
    """The algorithm's named configuration with the request's overrides and the device."""
    from h2r_pipeline.robot_imitation.rl_configs import default_config

    cfg = default_config(request.algorithm, request.config_name)
    names = {f.name for f in fields(cfg)}
    unknown = sorted(set(request.config_overrides) - names)
    if unknown:
        raise ValueError(f"config overrides for {type(cfg).__name__}: unknown fields "
                         f"{', '.join(unknown)}")
    overrides = {k: tuple(v) if isinstance(v, list) else v
                 for k, v in request.config_overrides.items()}
    overrides["device"] = device
    return replace(cfg, **overrides)


def evaluation_threshold_cm(env_kwargs: dict[str, Any]) -> float:
    """The env's own success threshold tau_d in cm (the evaluation scores episodes at it)."""
    from h2r_pipeline.robot_imitation.env import EnvConfig

    return 100.0 * float(env_kwargs.get("tau_d", EnvConfig().tau_d))


def evaluate(policy_path: str | Path, action: str, env_kwargs: dict[str, Any], episodes: int,
             seed: int) -> dict[str, float]:
    """Load a saved policy and roll it out ``episodes`` times in the env (seeds seed, seed+1...)."""
    from h2r_pipeline.robot_imitation.evaluation import evaluation_env_factory, rollout_episodes
    from h2r_pipeline.robot_imitation.policy import load_policy

    policy = load_policy(policy_path)
    tau_cm = evaluation_threshold_cm(env_kwargs)
    kw = dict(env_kwargs)
    kw.pop("tau_d", None)
    # success as Table 7 counts it: held for the authors' 10 steps within tau
    make = evaluation_env_factory(action, n_objects=int(kw.pop("n_objects", N_OBJECTS)),
                                  tau_d=tau_cm / 100.0, **kw)
    rows = rollout_episodes(policy, make, episodes, seed, thresholds_cm=(tau_cm,))
    return {
        "eval_episodes": int(len(rows)),
        "mean_return": float(rows["return"].mean()),
        "mean_discounted_return": float(rows["discounted_return"].mean()),
        "success_rate": float(rows["env_success"].mean()),
        "mean_episode_steps": float(rows["steps"].mean()),
        "policy_sha256": policy.sha256,
    }


def train_one_seed(request: TrainingRequest, seed: int, device: str = "cpu") -> dict[str, Any]:
    """Train one seed, save its policy under ``out_dir/seed_<seed>``, evaluate the saved copy."""
    import torch

    from h2r_pipeline.robot_imitation.training import train_policy

    config = build_config(request, device)
    torch.set_num_threads(max(1, int(config.torch_threads)))
    out = Path(request.out_dir) / f"seed_{seed}"
    started = time.time()
    result = train_policy(request.action, request.algorithm, config, out, seed=seed,
                          total_steps=request.total_steps, env_kwargs=request.env_kwargs)
    row = {"action": request.action, "algorithm": request.algorithm, "seed": int(seed),
           "steps": int(result.steps), "episodes": int(result.episodes),
           "train_seconds": float(result.seconds), "device": device,
           "policy_path": str(result.policy_path)}
    row.update(evaluate(result.policy_path, request.action, request.env_kwargs,
                        request.eval_episodes, request.eval_seed))
    row["wall_seconds"] = time.time() - started
    return row


def pick_best(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The seed with the highest success rate, then mean return; ties go to the lower seed."""
    if not rows:
        raise ValueError("no seeds trained")
    return max(rows, key=lambda r: (r["success_rate"], r["mean_return"], -r["seed"]))


def actor_gpus(request: TrainingRequest, cluster_gpus: float) -> float:
    """GPUs each actor asks for: the request's, else one when the cluster has a GPU."""
    if request.gpus_per_seed is not None:
        if request.gpus_per_seed > cluster_gpus:
            raise ValueError(f"gpus_per_seed={request.gpus_per_seed} but the cluster has "
                             f"{cluster_gpus:g} GPUs")
        return float(request.gpus_per_seed)
    return 1.0 if cluster_gpus >= 1 else 0.0


def wave_size(n_seeds: int, cpus_per_seed: float, free_cpus: float) -> int:
    """How many seed actors can hold their CPUs at once; 0 means none fits."""
    if cpus_per_seed <= 0:
        return n_seeds
    return min(n_seeds, int(math.floor(free_cpus / cpus_per_seed + 1e-9)))


class SeedTrainer:
    """A Ray actor that trains seeds; made remote in ``train_on_ray``."""

    def train(self, request: dict[str, Any], seed: int) -> dict[str, Any]:
        import ray

        device = "cuda" if ray.get_gpu_ids() else "cpu"
        return train_one_seed(TrainingRequest.from_dict(request), seed, device)


def train_on_ray(request: TrainingRequest, log=print) -> list[dict[str, Any]]:
    """Train every seed of ``request`` as Ray actors on the connected cluster."""
    import ray
    from ray.exceptions import GetTimeoutError

    gpus = actor_gpus(request, float(ray.cluster_resources().get("GPU", 0.0)))
    total = float(ray.cluster_resources().get("CPU", 0.0))
    if wave_size(1, request.cpus_per_seed, total) == 0:
        raise RuntimeError(f"each seed actor needs {request.cpus_per_seed:g} CPUs but the "
                           f"cluster has {total:g}; lower cpus_per_seed or add nodes")
    # other jobs may hold the CPUs for a while: wait for room for one actor, not forever
    deadline = time.monotonic() + request.timeout_s
    while (size := wave_size(len(request.seeds), request.cpus_per_seed,
                             float(ray.available_resources().get("CPU", 0.0)))) == 0:
        if time.monotonic() > deadline:
            raise RuntimeError(f"no {request.cpus_per_seed:g} CPUs came free on the cluster "
                               f"within {request.timeout_s:.0f} s")
        time.sleep(2.0)
    trainer = ray.remote(SeedTrainer)
    rows: list[dict[str, Any]] = []
    seeds = list(request.seeds)
    for start in range(0, len(seeds), size):
        wave = seeds[start:start + size]
        log(f"training seeds {wave} of {request.action} ({request.cpus_per_seed:g} CPU, "
            f"{gpus:g} GPU each)")
        actors = [trainer.options(num_cpus=request.cpus_per_seed, num_gpus=gpus).remote()
                  for _ in wave]
        try:
            refs = [a.train.remote(request.to_dict(), s) for a, s in zip(actors, wave,
                                                                       strict=True)]
            rows.extend(ray.get(refs, timeout=request.timeout_s))
        except GetTimeoutError as e:
            raise RuntimeError(f"seeds {wave} did not finish within {request.timeout_s:.0f} s "
                               f"(free resources: {ray.available_resources()})") from e
        finally:
            for a in actors:
                ray.kill(a)
    return rows


def write_rows(rows: list[dict[str, Any]], out_dir: str | Path) -> Path:
    """``seeds.json`` (one object per seed, best marked), written atomically."""
    from h2r_pipeline.storage.atomic import atomic_write_bytes

    best = pick_best(rows)
    doc = [{**r, "best": r["seed"] == best["seed"]} for r in sorted(rows, key=lambda r: r["seed"])]
    return atomic_write_bytes(Path(out_dir) / SEEDS_FILE, json.dumps(doc, indent=2).encode())


def main() -> None:
    """Read the request from Pipes, train on Ray, report the best seed as the materialisation."""
    import ray
    from dagster_pipes import open_dagster_pipes

    with open_dagster_pipes() as pipes:
        request = TrainingRequest.from_dict(dict(pipes.extras))
        ray.init(log_to_driver=False)
        try:
            rows = train_on_ray(request, log=pipes.log.info)
        finally:
            ray.shutdown()
        path = write_rows(rows, request.out_dir)
        best = pick_best(rows)
        pipes.report_asset_materialization(
            metadata={
                "best_seed": best["seed"],
                "best_policy": {"raw_value": best["policy_path"], "type": "path"},
                "best_success_rate": best["success_rate"],
                "best_mean_return": best["mean_return"],
                "seeds": len(rows),
                "steps_per_seed": request.total_steps,
                "device": best["device"],
                "seeds_file": {"raw_value": str(path), "type": "path"},
            }
        )


if __name__ == "__main__":
    main()
