import numpy as np
import pytest

from h2r_pipeline.video_understanding.language.captioning import (
    CommandResult,
    action_distribution,
    fuse_command,
    referring_command,
    referring_result,
)
from h2r_pipeline.vocabulary import ACTION_NAMES, MAX_COMMAND_WORDS, NONE_COMMAND, parse_command


def test_fusion_renders_the_ground_truth_template_of_the_top_action():
    res = fuse_command({"put_into": 0.7, "move": 0.2, "pick": 0.1},
                       {"pickable": [("red block", 0.9)], "placeable": [("yellow bowl", 0.8)]})
    assert res.command == "put red block into yellow bowl"
    parsed = parse_command(res.command)
    assert (parsed.action, parsed.object, parsed.target) == ("put_into", "red block", "yellow bowl")
    assert [c for c, _ in res.alternatives] == [
        "put red block into yellow bowl", "move red block to yellow bowl", "pick red block up"]
    # p(a) s(object) [s(target)], normalised over candidates
    joint = {"put": 0.7 * 0.9 * 0.8, "move": 0.2 * 0.9 * 0.8, "pick": 0.1 * 0.9}
    assert res.score == pytest.approx(joint["put"] / sum(joint.values()))
    assert sum(s for _, s in res.alternatives) == pytest.approx(1.0)
    assert res.reason == ""


def test_fusion_is_a_softmax_over_action_times_object_candidates():
    res = fuse_command({"pick": 0.6, "reach": 0.4},
                       {"pickable": [("red block", 0.5), ("red ball", 0.5)]}, top_k=4)
    probs = dict(res.alternatives)
    assert probs["pick red block up"] == pytest.approx(0.3)
    assert probs["reach red ball"] == pytest.approx(0.2)
    # an object candidate with a better score wins over the same action's other object
    res2 = fuse_command({"pick": 1.0}, {"pickable": [("red block", 0.2), ("blue cup", 0.6)]})
    assert res2.command == "pick blue cup up"


def test_without_placeable_only_target_free_actions_compete():
    res = fuse_command({"put_into": 0.9, "pick": 0.1}, {"pickable": [("green ball", 0.8)]})
    assert res.command == "pick green ball up"
    assert res.score == pytest.approx(1.0)
    assert "no placeable" in res.reason


def test_target_must_differ_from_the_object():
    res = fuse_command({"move": 0.9, "reach": 0.1},
                       {"pickable": [("red bowl", 0.9)], "placeable": [("red bowl", 0.9)]})
    assert res.command == "reach red bowl"


def test_missing_object_or_unparseable_phrase_gives_none_with_reason():
    for objects in ({}, {"pickable": []}, {"pickable": [("", 0.0)]},
                    {"pickable": [("big shiny metal gadget", 0.9)]},
                    {"pickable": [("red block into", 0.9)]}):
        res = fuse_command({"pick": 1.0}, objects)
        assert res.command == NONE_COMMAND
        assert "no pickable" in res.reason
    assert CommandResult.none("no hand detected").reason == "no hand detected"


def test_action_array_in_vocabulary_order_and_logits():
    probs = np.zeros(len(ACTION_NAMES))
    probs[ACTION_NAMES.index("reach")] = 1.0
    res = fuse_command(probs, {"pickable": [("white egg", 0.5)]})
    assert res.command == "reach white egg"
    logits = np.full(len(ACTION_NAMES), -5.0)
    logits[ACTION_NAMES.index("push_left")] = 3.0
    p = action_distribution(logits)
    assert p.sum() == pytest.approx(1.0) and p.argmax() == ACTION_NAMES.index("push_left")
    with pytest.raises(ValueError, match="unknown actions"):
        action_distribution({"fly": 1.0})
    with pytest.raises(ValueError, match="10 action scores"):
        action_distribution([0.5, 0.5])


def test_every_fused_command_fits_eight_words():
    probs = np.ones(len(ACTION_NAMES))
    res = fuse_command(probs, {"pickable": [("purple strawberry", 1.0)],
                               "placeable": [("orange basket", 1.0)]}, top_k=len(ACTION_NAMES))
    assert len(res.alternatives) == len(ACTION_NAMES)
    for cmd, _ in res.alternatives:
        assert len(cmd.split()) <= MAX_COMMAND_WORDS
        parse_command(cmd)


def test_referring_command_keeps_a_colour_only_where_two_objects_share_a_noun():
    assert referring_command("move brown pen to pink pen") == "move brown pen to pink pen"
    assert referring_command("put red coin into white cup") == "put coin into cup"
    assert referring_command("pick brown box up") == "pick box up"
    assert referring_command("put green block into yellow bowl") == "put block into bowl"
    # no colour word, a word that is not a colour, and none: as they are
    assert referring_command("reach wooden block") == "reach wooden block"
    assert referring_command(NONE_COMMAND) == NONE_COMMAND


def test_referring_result_words_every_alternative_and_merges_equal_ones():
    fused = fuse_command({"put_into": 1.0}, {"pickable": [("red coin", 0.9)],
                                             "placeable": [("white cup", 0.6),
                                                           ("red cup", 0.3)]})
    said = referring_result(fused)
    assert said.command == "put coin into cup" and said.score == fused.score
    assert [a for a, _ in said.alternatives] == ["put coin into cup"]
    assert said.alternatives[0][1] == pytest.approx(sum(s for _, s in fused.alternatives))
