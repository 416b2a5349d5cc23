import numpy as np
import pandas as pd
import pytest

from h2r_pipeline.video_understanding.language.command_evaluation import (
    ABLATIONS,
    ablations_of,
    bleu_table,
    hypotheses,
)
from h2r_pipeline.vocabulary import ACTION_NAMES


class Fixed:
    """A method that always says one command (stands in for an Algorithm 1 ablation)."""

    def __init__(self, text):
        self.text, self.calls = text, []

    def command(self, frames, indices, positions, probs):
        self.calls.append(positions)
        return type("R", (), {"command": self.text})()


class Baseline:
    def generate(self, clips):
        return ["pick red block"] * len(clips)


def test_hypotheses_rerun_each_method_and_say_none_without_a_clip():
    evaluated = pd.DataFrame([{"partition": "b", "video_id": "v", "command": "ours says"},
                              {"partition": "b", "video_id": "gone", "command": "none"}])
    keyframes = pd.DataFrame([{"partition": "b", "video_id": "v", "position": p} for p in (3, 1)])
    labels = pd.DataFrame([{"partition": "b", "video_id": "v",
                            **{f"p_{a}": 1 / len(ACTION_NAMES) for a in ACTION_NAMES}}])
    methods = {name: Fixed(name) for name in ABLATIONS}
    frames = [np.zeros((4, 4, 3), np.uint8)] * 4
    hyps = hypotheses(evaluated, lambda b, v: (frames, [0, 1, 2, 3]) if v == "v" else ([], []),
                      keyframes, labels, lambda b: methods, Baseline())
    assert hyps["ours"] == {("b", "v"): "ours says", ("b", "gone"): "none"}
    for name in ABLATIONS:
        assert hyps[name] == {("b", "v"): name, ("b", "gone"): "none"}
        assert methods[name].calls == [[1, 3]]  # keyframe positions in order
    assert hyps["video2command"] == {("b", "v"): "pick red block", ("b", "gone"): "none"}


def test_bleu_table_scores_every_method_per_split_with_exact_match():
    evaluated = pd.DataFrame([
        {"partition": "b", "video_id": "v", "split": "test", "gt_command": "pick red block"},
        {"partition": "b", "video_id": "w", "split": "novel", "gt_command": "push blue ball"}])
    hyps = {"ours": {("b", "v"): "pick red block", ("b", "w"): "push blue ball"},
            "other": {("b", "v"): "none", ("b", "w"): "push blue ball"}}
    df, exact = bleu_table(evaluated, hyps, {"test": "standard", "novel": "novel"})
    assert set(df["method"]) == {"ours", "other"} and set(df["split"]) == {"standard", "novel"}
    assert exact == {"ours / standard": 1.0, "other / standard": 0.0, "ours / novel": 1.0,
                     "other / novel": 1.0}
    ours = df[(df["method"] == "ours") & (df["split"] == "standard")]
    assert ours["bleu1"].tolist() == pytest.approx([1.0] * len(ours))


def test_the_ablations_switch_one_step_off_each():
    class Ours:
        def ablated(self, **changes):
            return changes

    out = ablations_of(Ours())
    assert list(out) == list(ABLATIONS)
    assert out["ours w/o key frame"] == {"use_keyframes": False}
    assert out["ours w/o object sel."]["selection"].enabled is False
