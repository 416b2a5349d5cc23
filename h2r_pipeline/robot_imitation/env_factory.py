"""The paper's env for one primitive, wrapped and vectorised for training, and the Welford
normaliser helpers (Eqs. 4-5) that move saved statistics between envs, checkpoints and
policies.

``make_env`` is what training, demonstrations, evaluation and command execution build;
``build_vec_env`` adds the privileged observation (Asym-PPO) and the normaliser and runs
``n_envs`` copies in SB3's vectorised env.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from h2r_pipeline.robot_imitation import ENV_ID
from h2r_pipeline.robot_imitation.asym_ppo import PrivilegedObservation
from h2r_pipeline.robot_imitation.normalization import WelfordNormalize
from h2r_pipeline.robot_imitation.observations import PAPER_OBSERVATION, wrap_observation
from h2r_pipeline.robot_imitation.rl_configs import AnyConfig
from h2r_pipeline.robot_imitation.training_rewards import wrap_training_reward
from h2r_pipeline.settings import N_OBJECTS

EnvFactory = Callable[[], gym.Env]


def make_env(action: str, seed: int | None = None, n_objects: int = N_OBJECTS,
             observation: str = PAPER_OBSERVATION, training_reward: str = "env",
             **env_kwargs: Any) -> gym.Env:
    """The paper's env for one primitive (the package import registers it), with the
    observation option ``observation`` (``observations``: the paper's state by default) and
    the training reward option ``training_reward`` (``training_rewards``: the env's own by
    default; evaluation never passes it)."""
    env = wrap_observation(gym.make(ENV_ID, task=action, n_objects=n_objects, **env_kwargs),
                           observation)
    env = wrap_training_reward(env, training_reward)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


class EpisodeRecorder(gym.Wrapper):
    """Records how the current episode came about (the env RNG state its reset started from,
    or its seed, and every action since), so that a checkpoint taken mid-episode can rebuild
    the env exactly: ``replay_episode`` resets from the same RNG state and replays the
    actions. Each reset rebuilds the physics world, so an episode is a function of the RNG
    state at its reset and its actions (``UR5eSuctionEnv._build_world``)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._record: dict[str, Any] = {"seed": None, "rng": None, "options": None,
                                        "actions": []}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        rng = None if seed is not None else self.env.unwrapped.np_random.bit_generator.state
        self._record = {"seed": seed, "rng": rng, "options": options, "actions": []}
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self._record["actions"].append(np.array(action, copy=True))
        return self.env.step(action)

    def episode_record(self) -> dict[str, Any]:
        """What ``replay_episode`` needs to rebuild the env as it is now."""
        return {**self._record, "actions": list(self._record["actions"])}

    def replay_episode(self, record: dict[str, Any]) -> None:
        """Bring the env (not the outer wrappers: the normaliser is restored on its own) to
        the state a recorded episode left it in."""
        if record["rng"] is not None:
            self.env.unwrapped.np_random.bit_generator.state = record["rng"]
        self.reset(seed=record["seed"], options=record["options"])
        if record["rng"] is not None:  # a seedless reset: put back the state it started from
            self._record["rng"] = record["rng"]
        for a in record["actions"]:
            self.step(a)


def wrap_for_training(env: gym.Env, algorithm: str, config: AnyConfig) -> gym.Env:
    """The episode recorder (exact resume), the privileged observation (Asym-PPO) and the
    Welford normaliser around ``env``."""
    env = EpisodeRecorder(env)
    if algorithm == "asym_ppo":
        env = PrivilegedObservation(env)
    if config.normalize:
        env = WelfordNormalize(env, indices=config.normalize_indices,
                               clip=config.normalize_clip)
    return env


def merge_normalizer_states(states: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Combine Welford statistics of several envs (Chan et al.'s parallel formula)."""
    if not states:
        raise ValueError("no normaliser states to merge")
    out = dict(states[0])
    n, mean, m2 = int(out["n"]), np.asarray(out["mean"], float), np.asarray(out["m2"], float)
    for s in states[1:]:
        nb, mb, m2b = int(s["n"]), np.asarray(s["mean"], float), np.asarray(s["m2"], float)
        tot = n + nb
        if tot == 0:
            continue
        delta = mb - mean
        mean = mean + delta * nb / tot
        m2 = m2 + m2b + delta ** 2 * n * nb / tot
        n = tot
    out.update(n=n, mean=mean.tolist(), m2=m2.tolist())
    return out


def normalizer_state(venv: VecEnv) -> dict[str, Any] | None:
    """The merged Welford statistics of a vectorised env's normalisers (None: not normalised)."""
    if not venv.has_attr("stats"):
        return None
    return merge_normalizer_states(venv.env_method("state_dict"))


def set_normalizer(venv: VecEnv, state: dict[str, Any] | None, frozen: bool | None = None) -> None:
    """Load saved statistics into every env's normaliser, optionally freezing them."""
    if state is None or not venv.has_attr("stats"):
        return
    venv.env_method("load_state_dict", state)
    if frozen is not None:
        venv.set_attr("frozen", frozen)


def normalize_with(state: dict[str, Any] | None, obs: np.ndarray) -> np.ndarray:
    """Apply saved Welford statistics (frozen) to raw observations of shape (..., n)."""
    obs = np.asarray(obs, dtype=np.float64).copy()
    if state is None:
        return obs.astype(np.float32)
    idx = np.asarray(state["indices"], dtype=int)
    n = int(state["n"])
    m2 = np.asarray(state["m2"], dtype=np.float64)
    std = np.sqrt(m2 / n) if n > 0 else np.ones_like(m2)
    part = (obs[..., idx] - np.asarray(state["mean"])) / (std + float(state["epsilon"]))
    if state.get("clip") is not None:
        part = np.clip(part, -state["clip"], state["clip"])
    obs[..., idx] = part
    return obs.astype(np.float32)


def build_vec_env(action: str, algorithm: str, config: AnyConfig, seed: int,
                   env_kwargs: dict[str, Any], env_factory: EnvFactory | None) -> VecEnv:
    """``config.n_envs`` wrapped training envs (``env_factory`` or the paper's), seeded."""
    def maker(i: int) -> Callable[[], gym.Env]:
        def _make() -> gym.Env:
            base = env_factory() if env_factory is not None else make_env(action, **env_kwargs)
            return wrap_for_training(base, algorithm, config)
        return _make

    fns = [maker(i) for i in range(config.n_envs)]
    if config.vec_env == "subproc" and config.n_envs > 1:
        venv: VecEnv = SubprocVecEnv(fns, start_method="fork")
    elif config.vec_env in ("dummy", "subproc"):
        venv = DummyVecEnv(fns)
    else:
        raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {config.vec_env!r}")
    venv.seed(seed)
    venv.action_space.seed(seed)
    return venv


