import math

import pytest
from nltk.translate.bleu_score import SmoothingFunction, sentence_bleu

from h2r_pipeline.video_understanding.language.metrics import (
    bleu_rows,
    corpus_bleu_scores,
    cumulative_weights,
    sentence_bleu_scores,
)


def test_identical_commands_score_one_in_both_styles():
    refs = ["put red block into yellow bowl", "pick blue ball up"]
    for fn in (sentence_bleu_scores, corpus_bleu_scores):
        scores = fn(refs, list(refs))
        assert scores.keys() == {"bleu1", "bleu2", "bleu3", "bleu4"}
        for v in scores.values():
            assert v == pytest.approx(1.0)


def test_sentence_style_matches_nltk_with_method1_and_cumulative_weights():
    ref, hyp = "put red block into yellow bowl", "put red block onto yellow plate"
    scores = sentence_bleu_scores([ref], [hyp])
    expected = sentence_bleu([ref.split()], hyp.split(), weights=(1 / 3, 1 / 3, 1 / 3),
                             smoothing_function=SmoothingFunction().method1)
    assert scores["bleu3"] == pytest.approx(expected)
    # unigram precision: 4 of 6 words match
    assert scores["bleu1"] == pytest.approx(4 / 6)
    assert scores["bleu1"] > scores["bleu2"] > scores["bleu3"] > scores["bleu4"] > 0


def test_sentence_style_is_mean_over_sentences_and_case_insensitive():
    refs = ["pick red ball up", "reach blue cup"]
    hyps = ["PICK Red Ball UP", "none"]
    scores = sentence_bleu_scores(refs, hyps)
    assert scores["bleu1"] == pytest.approx(0.5)


def test_corpus_style_differs_from_sentence_average():
    refs = ["pick red ball up", "move green block to white tray"]
    hyps = ["pick red ball up", "move green block to white plate"]
    s = sentence_bleu_scores(refs, hyps)
    c = corpus_bleu_scores(refs, hyps)
    assert c["bleu1"] == pytest.approx(9 / 10)
    assert s["bleu1"] == pytest.approx((1 + 5 / 6) / 2)
    assert not math.isclose(s["bleu4"], c["bleu4"])


def test_empty_hypothesis_scores_zero_and_mismatched_lengths_raise():
    assert sentence_bleu_scores(["pick red ball up"], [""])["bleu1"] == 0.0
    with pytest.raises(ValueError, match="one reference entry per hypothesis"):
        sentence_bleu_scores(["a b"], ["a b", "c"])
    with pytest.raises(ValueError, match="order"):
        cumulative_weights(5)


def test_bleu_rows_have_table_columns_for_both_styles():
    rows = bleu_rows("ours", "standard", ["reach red cup"], ["reach red cup"])
    assert [r["style"] for r in rows] == ["sentence", "corpus"]
    assert set(rows[0]) == {"method", "split", "style", "bleu1", "bleu2", "bleu3", "bleu4", "videos"}
    assert rows[1]["videos"] == 1
