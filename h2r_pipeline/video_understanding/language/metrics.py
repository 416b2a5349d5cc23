"""BLEU-1..4 for video-to-command generation (Tables 5-6), computed with NLTK only.

Two named styles, because the paper's rows mix them (see reference facts, "BLEU"):

* ``sentence`` - the authors' style: NLTK ``sentence_bleu`` per command with cumulative uniform
  weights (BLEU-n averages the 1..n-gram precisions), ``SmoothingFunction().method1``,
  lower-cased whitespace tokens, averaged over sentences.
* ``corpus`` - corpus-level BLEU as the Video2Command baselines reported it (coco-caption style):
  NLTK ``corpus_bleu`` over all commands at once, no smoothing.

Top-k accuracy of the action classifier lives with the TSM code, not here.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

from nltk.translate.bleu_score import SmoothingFunction, corpus_bleu, sentence_bleu

#: The styles a BLEU row can carry, as in the ``style`` column of ``command_bleu``.
STYLES: tuple[str, ...] = ("sentence", "corpus")
#: Largest n-gram order reported.
MAX_ORDER = 4

Reference = str | Sequence[str]


def tokenize(text: str) -> list[str]:
    """Lower-case whitespace tokens (NLTK's word_tokenize needs data we cannot download)."""
    return text.lower().split()


def cumulative_weights(n: int) -> tuple[float, ...]:
    """Uniform weights over 1..n-grams: BLEU-n in the cumulative sense."""
    if not 1 <= n <= MAX_ORDER:
        raise ValueError(f"BLEU order must be in 1..{MAX_ORDER}, got {n}")
    return tuple([1.0 / n] * n)


def _tokenized_refs(refs: Sequence[Reference], hyps: Sequence[str]) -> list[list[list[str]]]:
    if len(refs) != len(hyps):
        raise ValueError(f"BLEU needs one reference entry per hypothesis: got {len(refs)} "
                         f"references for {len(hyps)} hypotheses")
    out = []
    for r in refs:
        group = [r] if isinstance(r, str) else list(r)
        if not group:
            raise ValueError("a hypothesis has an empty list of references")
        out.append([tokenize(x) for x in group])
    return out


def sentence_bleu_scores(refs: Sequence[Reference], hyps: Sequence[str]) -> dict[str, float]:
    """Authors' style BLEU-1..4: mean over sentences of smoothed NLTK ``sentence_bleu``.

    ``refs[i]`` is the reference command of ``hyps[i]`` (a string, or a list of strings when a
    video has several). An empty hypothesis scores 0. Returns ``{"bleu1": ..., "bleu4": ...}``.
    """
    ref_tokens = _tokenized_refs(refs, hyps)
    if not hyps:
        raise ValueError("BLEU of an empty set of hypotheses is undefined")
    smooth = SmoothingFunction().method1
    out: dict[str, float] = {}
    for n in range(1, MAX_ORDER + 1):
        w = cumulative_weights(n)
        total = 0.0
        for r, h in zip(ref_tokens, hyps, strict=True):
            hyp = tokenize(h)
            if hyp:
                total += float(sentence_bleu(r, hyp, weights=w, smoothing_function=smooth))
        out[f"bleu{n}"] = total / len(hyps)
    return out


def corpus_bleu_scores(refs: Sequence[Reference], hyps: Sequence[str]) -> dict[str, float]:
    """Corpus-level BLEU-1..4 (NLTK ``corpus_bleu``, cumulative weights, no smoothing)."""
    ref_tokens = _tokenized_refs(refs, hyps)
    if not hyps:
        raise ValueError("BLEU of an empty set of hypotheses is undefined")
    hyp_tokens = [tokenize(h) for h in hyps]
    out: dict[str, float] = {}
    with warnings.catch_warnings():
        # NLTK warns when an n-gram order has no match; the score is then 0, which is the answer
        warnings.simplefilter("ignore", UserWarning)
        for n in range(1, MAX_ORDER + 1):
            out[f"bleu{n}"] = float(corpus_bleu(ref_tokens, hyp_tokens, weights=cumulative_weights(n)))
    return out


def bleu_rows(method: str, split: str, refs: Sequence[Reference], hyps: Sequence[str]) -> list[dict]:
    """Rows of the ``command_bleu`` table (Tables 5-6 shape) for one method and split.

    One row per style with columns ``method, split, style, bleu1..bleu4, videos``.
    """
    rows = []
    for style, fn in (("sentence", sentence_bleu_scores), ("corpus", corpus_bleu_scores)):
        scores = fn(refs, hyps)
        rows.append({"method": method, "split": split, "style": style, **scores,
                     "videos": len(hyps)})
    return rows
