"""The LLaVA backend of object naming (Sec. 3.4.1): the authors' VLM, from a local folder.

The crop is shown to a ``transformers`` LLaVA model with the authors' closed-vocabulary question
("the <colour> <object>"), decoded greedily, and the answer parsed back to the vocabulary. The
weights are the user's (GBs); nothing is downloaded.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from h2r_pipeline.video_understanding.objects.object_naming import (
    COLOUR_NAMES,
    UNNAMED,
    check_crops,
    crop_roles,
)
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS, categories


def closed_vocabulary_prompt(category_names: Iterable[str] | None = None,
                             colours: Iterable[str] | None = None) -> str:
    """The authors' closed-vocabulary question: answer "the <colour> <object>" from the lists."""
    cols = ", ".join(colours or COLOUR_NAMES)
    cats = ", ".join(category_names or CATEGORIES)
    return ("What is the main object in this image? Choose its colour from: " + cols +
            ". Choose the object from: " + cats +
            ". Answer only in the form: the <colour> <object>.")


_WORD = re.compile(r"[a-z]+")


def parse_answer(text: str, category_names: Iterable[str] | None = None) -> str | None:
    """Parse a VLM answer (e.g. "The red block.") to a vocabulary phrase, or None.

    The first colour word and the first category word after it (or before it, if none follows)
    make the phrase; simple plurals ("blocks", "boxes") are singularised.
    """
    cats = set(category_names or CATEGORIES)
    words = _WORD.findall(text.lower())
    colour_pos = next((i for i, w in enumerate(words) if w in COLOURS), None)
    if colour_pos is None:
        return None

    def as_cat(w: str) -> str | None:
        if w in cats:
            return w
        if w.endswith("es") and w[:-2] in cats:
            return w[:-2]
        if w.endswith("s") and w[:-1] in cats:
            return w[:-1]
        return None

    after = [as_cat(w) for w in words[colour_pos + 1:]]
    before = [as_cat(w) for w in words[:colour_pos]]
    cat = next((c for c in after if c), None) or next((c for c in before if c), None)
    if cat is None:
        return None
    return f"{words[colour_pos]} {cat}"


@dataclass(frozen=True)
class LlavaNamerConfig:
    """Generation settings: greedy decoding with a short answer."""

    max_new_tokens: int = 12
    #: prompt template; ``{question}`` is replaced, ``<image>`` marks the image (LLaVA-1.5 style)
    template: str = "USER: <image>\n{question} ASSISTANT:"
    batch_size: int = 4


class LlavaNamer:
    """LLaVA (``LlavaForConditionalGeneration`` + ``AutoProcessor``) from a local directory.

    ``generate_kwargs`` are passed to ``generate`` (on top of greedy decoding); the score of a
    phrase is the geometric mean probability of the generated tokens.
    """

    def __init__(self, model, processor, config: LlavaNamerConfig | None = None,
                 generate_kwargs: dict | None = None) -> None:
        self.model = model.eval()
        self.processor = processor
        self.config = config or LlavaNamerConfig()
        self.generate_kwargs = dict(generate_kwargs or {})

    @classmethod
    def load(cls, model_dir: str | Path, config: LlavaNamerConfig | None = None,
             generate_kwargs: dict | None = None, device: str = "cpu") -> LlavaNamer:
        """Load model and processor with ``local_files_only=True`` (nothing is downloaded)."""
        from transformers import AutoProcessor, LlavaForConditionalGeneration

        model_dir = Path(model_dir)
        if not (model_dir / "config.json").is_file():
            raise FileNotFoundError(f"{model_dir} holds no LLaVA model (config.json missing)")
        try:
            model = LlavaForConditionalGeneration.from_pretrained(model_dir, local_files_only=True)
            processor = AutoProcessor.from_pretrained(model_dir, local_files_only=True)
        except (OSError, ValueError) as e:
            raise ValueError(f"cannot load LLaVA from {model_dir}: {e}") from e
        return cls(model.to(device), processor, config, generate_kwargs)

    def prompt(self, role: str | None = None) -> str:
        cats = [c.name for c in categories(role=role)] if role in ("pickable", "placeable") \
            else None
        return self.config.template.format(question=closed_vocabulary_prompt(cats))

    def answer(self, crops: Sequence[np.ndarray], roles: Sequence[str | None] | None = None
               ) -> list[tuple[str, float]]:
        """Raw decoded answers with their geometric-mean token probabilities."""
        import torch
        from PIL import Image

        check_crops(crops)
        rl = crop_roles(roles, len(crops))
        out: list[tuple[str, float]] = []
        tok = getattr(self.processor, "tokenizer", self.processor)
        pad_id = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
        bs = max(1, self.config.batch_size)
        for s in range(0, len(crops), bs):
            imgs = [Image.fromarray(cv2.cvtColor(c, cv2.COLOR_BGR2RGB)) for c in crops[s:s + bs]]
            texts = [self.prompt(r) for r in rl[s:s + bs]]
            inputs = self.processor(images=imgs, text=texts, return_tensors="pt", padding=True)
            inputs = {k: v.to(self.model.device) for k, v in inputs.items()}
            with torch.no_grad():
                gen = self.model.generate(**inputs, do_sample=False,
                                          max_new_tokens=self.config.max_new_tokens,
                                          return_dict_in_generate=True, output_scores=True,
                                          pad_token_id=pad_id, **self.generate_kwargs)
            new = gen.sequences[:, inputs["input_ids"].shape[1]:]
            logp = torch.stack([sc.log_softmax(-1) for sc in gen.scores], dim=1)
            tok_lp = logp.gather(-1, new.unsqueeze(-1)).squeeze(-1)
            mask = new != pad_id
            for i in range(len(imgs)):
                n = int(mask[i].sum())
                prob = float(torch.exp(tok_lp[i][mask[i]].mean())) if n else 0.0
                text = self.processor.batch_decode(new[i:i + 1], skip_special_tokens=True)[0]
                out.append((text.strip(), prob))
        return out

    def name(self, crops: Sequence[np.ndarray],
             roles: Sequence[str | None] | None = None) -> list[tuple[str, float]]:
        rl = crop_roles(roles, len(crops))
        res = []
        for (text, prob), r in zip(self.answer(crops, rl), rl, strict=True):
            cats = [c.name for c in categories(role=r)] if r in ("pickable", "placeable") else None
            phrase = parse_answer(text, cats) or parse_answer(text)
            res.append((phrase, prob) if phrase else (UNNAMED, 0.0))
        return res
