"""The Captioning Scheme (Sec. 3.4.3): fuse the action and the interacted objects into a command.

Eq. (3), S_i = A_i + I_i: the action distribution of the AUM and the object phrases of the
IOUM are fused by a softmax over all (action, object[, target]) candidates - the joint
log-score log p(a) + log s(object) [+ log s(target)] normalised over candidates, i.e. the
normalised product - and the best candidate is rendered in the grammar-free templates of
``vocabulary`` (at most 8 words), the same templates as the ground truth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from h2r_pipeline.vocabulary import (
    ACTION_NAMES,
    ACTIONS,
    NONE_COMMAND,
    parse_command,
    phrase_problem,
    render_command,
    split_phrase,
)

Candidates = Sequence[tuple[str, float]]


@dataclass
class CommandResult:
    """A fused command, its probability among the candidates, the top-k alternatives, and why.

    ``alternatives`` includes the chosen command first; ``reason`` is empty for a normal fusion
    and says what was missing when the command is ``none``.
    """

    command: str
    score: float
    alternatives: list[tuple[str, float]] = field(default_factory=list)
    reason: str = ""

    @classmethod
    def none(cls, reason: str) -> CommandResult:
        """The ``none`` command for a video the captioner cannot describe (no hand, no object)."""
        return cls(NONE_COMMAND, 0.0, [], reason)


def action_distribution(action_probs: Mapping[str, float] | Sequence[float] | np.ndarray
                        ) -> np.ndarray:
    """Action probabilities over ``vocabulary.ACTION_NAMES``.

    Accepts a dict action -> probability (missing actions get 0) or an array in
    ``ACTION_NAMES`` order. Non-negative values are normalised to sum 1; an array with negative
    entries is taken as logits and soft-maxed.
    """
    if isinstance(action_probs, Mapping):
        unknown = set(action_probs) - set(ACTION_NAMES)
        if unknown:
            raise ValueError(f"unknown actions {sorted(unknown)}; expected {', '.join(ACTION_NAMES)}")
        p = np.array([float(action_probs.get(a, 0.0)) for a in ACTION_NAMES])
    else:
        p = np.asarray(action_probs, float).reshape(-1)
        if p.shape != (len(ACTION_NAMES),):
            raise ValueError(f"expected {len(ACTION_NAMES)} action scores in ACTION_NAMES order, "
                             f"got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"action scores must be finite, got {p}")
    if (p < 0).any():
        e = np.exp(p - p.max())
        return e / e.sum()
    s = p.sum()
    if s <= 0:
        raise ValueError("action probabilities are all zero")
    return p / s


def is_phrase(phrase: str | None) -> bool:
    """True for an object phrase commands may carry: 1-3 plain words, colour optional
    (``red block``, ``can``, ``wooden block``; open vocabulary, see ``vocabulary.parse_command``)."""
    return bool(phrase) and phrase_problem(phrase) is None


def _clean(cands: Candidates | None) -> list[tuple[str, float]]:
    """Valid phrases with positive scores; the best score kept for duplicates."""
    best: dict[str, float] = {}
    for phrase, score in cands or []:
        if is_phrase(phrase) and score > 0:
            best[phrase] = max(best.get(phrase, 0.0), float(score))
    return list(best.items())


def referring_command(command: str) -> str:
    """The command the way people write one about their own footage: an object's colour word
    only where the two objects share a noun (``move pen to pink pen``), the bare noun elsewhere
    (``put coin into cup``, ``pick box up``). The same action and objects, only worded so.
    ``none`` and commands without a colour word come back as they are."""
    if command == NONE_COMMAND:
        return command
    parsed = parse_command(command)
    phrases = [parsed.object] + ([parsed.target] if parsed.target else [])
    parts = [split_phrase(p) for p in phrases]
    nouns = [noun for _, noun in parts]
    said = [p if colour and nouns.count(noun) > 1 else noun
            for p, (colour, noun) in zip(phrases, parts, strict=True)]
    return render_command(parsed.action, said[0], said[1] if len(said) > 1 else None)


def referring_result(result: CommandResult) -> CommandResult:
    """:func:`referring_command` on a fused result's command and on each alternative (the
    alternatives that become equal keep their summed score, in order)."""
    alts: dict[str, float] = {}
    for text, score in result.alternatives:
        key = referring_command(text)
        alts[key] = alts.get(key, 0.0) + float(score)
    return CommandResult(referring_command(result.command), result.score,
                         list(alts.items()), result.reason)


def fuse_command(action_probs: Mapping[str, float] | Sequence[float] | np.ndarray,
                 objects: Mapping[str, Candidates], top_k: int = 3) -> CommandResult:
    """Eq. (3): the most probable command over action x object (x target) candidates.

    ``objects`` maps a role (``pickable``, ``placeable``) to phrase candidates with scores,
    e.g. ``{"pickable": [("red block", 0.9)], "placeable": [("yellow bowl", 0.8)]}``. An
    action with a ``{target}`` needs a placeable phrase different from the object; without one,
    only target-free actions compete. No pickable phrase gives the ``none`` command.
    """
    p_action = action_distribution(action_probs)
    picks = _clean(objects.get("pickable"))
    places = _clean(objects.get("placeable"))
    if not picks:
        return CommandResult.none("no pickable object was named")
    logs: list[tuple[float, str]] = []
    for a, pa in zip(ACTION_NAMES, p_action, strict=True):
        if pa <= 0:
            continue
        needs_target = ACTIONS[a].needs_target
        for obj, so in picks:
            targets = [(t, st) for t, st in places if t != obj] if needs_target else [(None, 1.0)]
            for tgt, st in targets:
                try:
                    text = render_command(a, obj, tgt)
                except ValueError:  # over the 8-word limit
                    continue
                logs.append((float(np.log(pa) + np.log(so) + np.log(st)), text))
    if not logs:
        return CommandResult.none("no action fits the named objects")
    scores = np.array([x[0] for x in logs])
    probs = np.exp(scores - scores.max())
    probs /= probs.sum()
    order = np.argsort(-probs, kind="stable")
    alts = [(logs[i][1], float(probs[i])) for i in order[:max(1, top_k)]]
    reason = "" if places or not any(ACTIONS[a].needs_target for a in ACTION_NAMES) else \
        "no placeable object: only actions without a target were considered"
    return CommandResult(alts[0][0], alts[0][1], alts, reason)
