"""A randomly initialised LLaVA saved to a folder, for tests of the local-LLaVA namer path.

A word-level tokenizer over the closed-vocabulary prompt's words keeps it tiny (a few KB of
weights); tests check loading, prompting and parsing, never naming quality.
"""

from __future__ import annotations

from pathlib import Path

import torch

from h2r_pipeline.video_understanding.objects.llava_namer import closed_vocabulary_prompt
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS


def save_tiny_llava(folder: Path, seed: int = 0) -> dict[str, int]:
    """Write model and processor to ``folder``; returns the tokenizer's vocabulary."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import (
        CLIPImageProcessor,
        CLIPVisionConfig,
        LlamaConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
        PreTrainedTokenizerFast,
    )

    torch.manual_seed(seed)
    words = ["<unk>", "<pad>", "<s>", "</s>", "<image>", "USER:", "ASSISTANT:"]
    words += closed_vocabulary_prompt().replace(",", " ").replace(".", " ").split()
    words += list(COLOURS) + list(CATEGORIES) + ["the"]
    vocab = {w: i for i, w in enumerate(dict.fromkeys(words))}
    backend = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    backend.decoder = decoders.WordPiece(prefix="##")
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=backend, unk_token="<unk>",
                                        pad_token="<pad>", bos_token="<s>", eos_token="</s>",
                                        extra_special_tokens={"image_token": "<image>"})
    image_processor = CLIPImageProcessor(size={"shortest_edge": 32},
                                         crop_size={"height": 32, "width": 32})
    processor = LlavaProcessor(image_processor=image_processor, tokenizer=tokenizer,
                               patch_size=8, vision_feature_select_strategy="default",
                               num_additional_image_tokens=1)
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1,
                                       num_attention_heads=2, image_size=32, patch_size=8),
        text_config=LlamaConfig(vocab_size=len(vocab), hidden_size=16, intermediate_size=32,
                                num_hidden_layers=1, num_attention_heads=2,
                                num_key_value_heads=2, max_position_embeddings=256),
        image_token_id=vocab["<image>"], vision_feature_layer=-1,
        vision_feature_select_strategy="default")
    folder.mkdir(parents=True, exist_ok=True)
    LlavaForConditionalGeneration(config).save_pretrained(folder)
    processor.save_pretrained(folder)
    return vocab
