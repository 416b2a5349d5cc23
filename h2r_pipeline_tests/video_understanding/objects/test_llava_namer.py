"""The LLaVA backend of object naming, on a tiny randomly initialised LLaVA the test saves."""

import numpy as np
import pytest
from tiny_llava import save_tiny_llava

from h2r_pipeline.video_understanding.objects.llava_namer import (
    LlavaNamer,
    closed_vocabulary_prompt,
    parse_answer,
)
from h2r_pipeline.video_understanding.objects.object_naming import UNNAMED
from h2r_pipeline.vocabulary import CATEGORIES, COLOURS


def test_parse_answer_maps_free_text_to_vocabulary_phrases():
    assert parse_answer("The red block.") == "red block"
    assert parse_answer("the Yellow   bowl") == "yellow bowl"
    assert parse_answer("It is a block, red in colour") == "red block"
    assert parse_answer("two green apples") == "green apple"
    assert parse_answer("a shiny thing") is None
    assert parse_answer("the red thing") is None
    assert parse_answer("the red bowl", category_names=["block"]) is None


def test_prompt_lists_every_colour_and_category():
    prompt = closed_vocabulary_prompt()
    for w in list(COLOURS) + list(CATEGORIES):
        assert w in prompt
    assert "the <colour> <object>" in prompt


# ---- LLaVA backend with a tiny randomly initialised model ---------------------------------


@pytest.fixture(scope="module")
def tiny_llava_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny_llava")
    return d, save_tiny_llava(d, seed=0)


def test_llava_namer_loads_locally_prompts_and_parses_a_forced_answer(tiny_llava_dir):
    d, vocab = tiny_llava_dir
    answer = [vocab["the"], vocab["red"], vocab["block"], vocab["</s>"]]

    def force(batch_id, input_ids):  # make the random model say "the red block"
        n_new = len(input_ids) - prompt_len[0]
        return [answer[min(n_new, len(answer) - 1)]]

    namer = LlavaNamer.load(d, generate_kwargs={"prefix_allowed_tokens_fn": force})
    crops = [np.zeros((30, 40, 3), np.uint8), np.full((20, 20, 3), 200, np.uint8)]
    prompt_len = [len(namer.processor(images=[crops[0]], text=[namer.prompt()])["input_ids"][0])]
    assert "yellow" in namer.prompt() and "basket" in namer.prompt()
    texts = namer.answer(crops[:1])
    assert texts[0][0] == "the red block"
    assert 0.0 < texts[0][1] <= 1.0
    assert namer.name(crops[:1]) == [("red block", texts[0][1])]


def test_llava_namer_random_answers_are_phrases_or_unnamed(tiny_llava_dir):
    d, _ = tiny_llava_dir
    namer = LlavaNamer.load(d)
    out = namer.name([np.zeros((30, 40, 3), np.uint8)] * 2, roles=["pickable", "placeable"])
    assert len(out) == 2
    for phrase, score in out:
        assert phrase == UNNAMED or parse_answer(phrase) == phrase
        assert 0.0 <= score <= 1.0


def test_llava_namer_load_names_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        LlavaNamer.load(tmp_path)
