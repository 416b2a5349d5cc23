"""A trained primitive as the pipeline keeps it: the deterministic actor and its frozen
Welford normaliser (Eqs. 4-5), small enough to commit.

``Policy.save`` writes ``actor.pt`` (layer spec + weights, no pickled classes) and
``policy.json`` (format, training metadata, normaliser, sha256) atomically; ``load_policy``
reads and verifies them; ``export_policy`` extracts one from a trained SB3 model. Where
committed policies live and their manifests: ``h2r_pipeline.model_store``.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from h2r_pipeline.model_store import json_default, learner, method_name
from h2r_pipeline.robot_imitation.env_factory import normalize_with
from h2r_pipeline.storage.atomic import atomic_torch_save, atomic_write_text

POLICY_FORMAT = "h2r-policy/1"


class ResidualActor(th.nn.Module):
    """a(s) = clip(a_base(s) + scale * r(s), -1, 1): a frozen base actor (the cloned one) and
    a residual whose last layer starts at zero, so the start is the base exactly and the
    residual can move each action by at most ``scale`` (residual RL, Silver et al. 2018).
    The residual may read a longer observation than the base (``observations``: the paper's
    state plus the hold progress); the base reads the observation's first entries, the
    ones it was cloned on."""

    def __init__(self, base: th.nn.Module, residual: th.nn.Module, scale: float) -> None:
        super().__init__()
        self.base, self.residual, self.scale = base, residual, float(scale)
        for q in self.base.parameters():
            q.requires_grad_(False)
        first = next((m for m in self.base.modules() if isinstance(m, th.nn.Linear)), None)
        self.base_inputs = None if first is None else int(first.in_features)

    def base_action(self, x: th.Tensor) -> th.Tensor:
        """The frozen base's action on the entries it was cloned on."""
        n = self.base_inputs
        with th.no_grad():
            return self.base(x if n is None or x.shape[-1] == n else x[..., :n])

    def forward(self, x: th.Tensor) -> th.Tensor:
        base = self.base_action(x)
        return (base + self.scale * self.residual(x)).clamp(-1.0, 1.0)


def _layer_spec(module: th.nn.Module) -> list[list[Any]]:
    """Flatten a Sequential of Linear/ReLU/Tanh/Hardtanh (and residual actors) into a plain
    list (for JSON)."""
    spec: list[list[Any]] = []
    items = list(module.children()) if isinstance(module, th.nn.Sequential) else [module]
    for m in items:
        if isinstance(m, th.nn.Sequential):
            spec.extend(_layer_spec(m))
        elif isinstance(m, ResidualActor):
            spec.append(["residual", m.scale, _layer_spec(m.base), _layer_spec(m.residual)])
        elif isinstance(m, th.nn.Linear):
            spec.append(["linear", m.in_features, m.out_features])
        elif isinstance(m, th.nn.ReLU):
            spec.append(["relu"])
        elif isinstance(m, th.nn.Tanh):
            spec.append(["tanh"])
        elif isinstance(m, th.nn.Hardtanh):
            spec.append(["hardtanh"])
        else:
            raise ValueError(f"cannot export actor layer {type(m).__name__}")
    return spec


def _build_from_spec(spec: Sequence[Sequence[Any]]) -> th.nn.Sequential:
    """The Sequential a ``_layer_spec`` list describes (weights uninitialised)."""
    layers: list[th.nn.Module] = []
    for item in spec:
        kind = item[0]
        if kind == "linear":
            layers.append(th.nn.Linear(int(item[1]), int(item[2])))
        elif kind == "relu":
            layers.append(th.nn.ReLU())
        elif kind == "tanh":
            layers.append(th.nn.Tanh())
        elif kind == "hardtanh":
            layers.append(th.nn.Hardtanh(-1.0, 1.0))
        elif kind == "residual":
            layers.append(ResidualActor(_build_from_spec(item[2]), _build_from_spec(item[3]),
                                        float(item[1])))
        else:
            raise ValueError(f"unknown layer kind {kind!r} in policy spec")
    return th.nn.Sequential(*layers)


def deterministic_actor(model: BaseAlgorithm, algorithm: str) -> th.nn.Sequential:
    """The deterministic action map obs -> action in [-1, 1] of a trained SB3 model."""
    pol = model.policy
    if algorithm in ("td3", "ddpg"):
        seq = copy.deepcopy(pol.actor.mu)
    elif algorithm == "sac":
        seq = th.nn.Sequential(copy.deepcopy(pol.actor.latent_pi), copy.deepcopy(pol.actor.mu),
                               th.nn.Tanh())
    else:
        seq = th.nn.Sequential(copy.deepcopy(pol.mlp_extractor.policy_net),
                               copy.deepcopy(pol.action_net), th.nn.Hardtanh(-1.0, 1.0))
    flat = _build_from_spec(_layer_spec(seq))
    flat.load_state_dict({k: v for k, v in zip(flat.state_dict(), seq.state_dict().values(),
                                                   strict=True)})
    return flat.cpu().eval()


@dataclass
class Policy:
    """A trained primitive: ``act(obs)`` maps a raw env observation to an action (deterministic).

    ``normalizer`` holds frozen Welford statistics (``WelfordNormalize.state_dict()``); the
    actor sees normalised observations as in training.
    """

    actor: th.nn.Sequential
    normalizer: dict[str, Any] | None
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        x = normalize_with(self.normalizer, x[None] if single else x)
        with th.no_grad():
            a = self.actor(th.as_tensor(x)).numpy()
        return a[0] if single else a

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)

    @property
    def algorithm(self) -> str:
        """What trained it (``model_store.method_name``: ``bc+dagger``, ``td3 (from bc)``, ...)."""
        return method_name(self.meta) if "config" in self.meta else str(
            self.meta.get("algorithm", "unknown"))

    @property
    def learner(self) -> str:
        """The RL algorithm its run was set up with (``td3``, ``sac``, ...)."""
        return learner(self.meta)

    @property
    def action(self) -> str:
        return str(self.meta.get("action", "unknown"))

    @property
    def sha256(self) -> str:
        """Hash of the weights and normaliser (the checkpoint hash of the evaluation table)."""
        h = hashlib.sha256()
        for k, v in self.actor.state_dict().items():
            h.update(k.encode())
            h.update(v.detach().cpu().numpy().tobytes())
        h.update(json.dumps(self.normalizer, sort_keys=True).encode())
        return h.hexdigest()

    def save(self, directory: str | Path) -> Path:
        """Write ``actor.pt`` and ``policy.json`` atomically into ``directory``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        atomic_torch_save({"spec": _layer_spec(self.actor), "state_dict": self.actor.state_dict()},
                           d / "actor.pt")
        doc = {"format": POLICY_FORMAT, **self.meta, "normalizer": self.normalizer,
               "sha256": self.sha256}
        atomic_write_text(d / "policy.json", json.dumps(doc, indent=2, default=json_default))
        self.path = d
        return d


def load_policy(path: str | Path) -> Policy:
    """Load a policy saved by ``Policy.save`` (a folder, its ``policy.json``, or a training dir)."""
    p = Path(path)
    if p.is_file() and p.name == "policy.json":
        p = p.parent
    if (p / "policy" / "policy.json").exists():
        p = p / "policy"
    meta_path, actor_path = p / "policy.json", p / "actor.pt"
    if not meta_path.exists() or not actor_path.exists():
        raise FileNotFoundError(f"{p}: not a policy folder (needs policy.json and actor.pt)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{meta_path}: invalid JSON ({e})") from e
    if meta.get("format") != POLICY_FORMAT:
        raise ValueError(f"{meta_path}: format {meta.get('format')!r}, expected {POLICY_FORMAT!r}")
    try:
        blob = th.load(actor_path, map_location="cpu", weights_only=True)
        actor = _build_from_spec(blob["spec"])
        actor.load_state_dict(blob["state_dict"])
    except Exception as e:  # corrupt or foreign file
        raise ValueError(f"{actor_path}: cannot load actor weights ({e})") from e
    normalizer = meta.pop("normalizer", None)
    meta.pop("format", None)
    saved_hash = meta.pop("sha256", None)
    policy = Policy(actor.eval(), normalizer, meta, p)
    if saved_hash is not None and saved_hash != policy.sha256:
        raise ValueError(f"{p}: weights do not match the sha256 in policy.json")
    return policy


def export_policy(model: BaseAlgorithm, algorithm: str, normalizer: dict[str, Any] | None,
                  meta: dict[str, Any]) -> Policy:
    """The deterministic actor of ``model`` with its normaliser, as a ``Policy``."""
    if normalizer is not None and algorithm == "asym_ppo":
        normalizer = _public_half(normalizer, model.observation_space.shape[0] // 2)
    full = {**meta, "learner": algorithm}
    return Policy(deterministic_actor(model, algorithm), normalizer,
                  {**full, "algorithm": method_name(full)})


def _public_half(state: dict[str, Any], size: int) -> dict[str, Any]:
    """Restrict Asym-PPO's normaliser to the actor's (noisy, public) half."""
    idx = np.asarray(state["indices"])
    keep = idx < size
    return {**state, "indices": idx[keep].tolist(),
            "mean": np.asarray(state["mean"])[keep].tolist(),
            "m2": np.asarray(state["m2"])[keep].tolist()}


