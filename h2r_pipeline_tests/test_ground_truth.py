"""Commands scored against the labelled ones: matched, wrong in which part, or unverified."""

from h2r_pipeline import ground_truth as gt


def test_a_command_is_scored_by_command_action_and_object():
    assert gt.command_verdict("pick red block up", "pick  red block up") == {
        "command_matched": True, "action_matched": True, "object_matched": True}
    assert gt.command_verdict("reach red block", "put red block into yellow bowl") == {
        "command_matched": False, "action_matched": False, "object_matched": True}
    assert gt.command_verdict("none", "pick blue cup up") == {
        "command_matched": False, "action_matched": False, "object_matched": False}


def test_without_ground_truth_every_outcome_is_unverified_even_a_successful_run():
    verdict = gt.command_verdict("pick red block up", None)
    assert set(verdict.values()) == {None}
    assert gt.verdict_label(verdict, executed=True, success=True).startswith("unverified")
    assert not gt.verified_success(verdict, executed=True, success=True)
    wrong = gt.command_verdict("pick red block up", "pick blue cup up")
    assert not gt.verified_success(wrong, executed=True, success=True)
    assert gt.verdict_label(wrong, True, True) == ("command wrong (action matched, object "
                                                   "wrong); executed: success")


def test_the_headline_puts_matched_commands_beside_executed_ones():
    verdicts = [gt.command_verdict("reach a", "reach a"), gt.command_verdict("reach a", "reach b"),
                gt.command_verdict("reach c", None)]
    assert gt.headline(verdicts, [True, True, False]) == {
        "label_match": "1/2 (50%)", "executed": "2/3 (67%)"}
    assert gt.headline([verdicts[2]], [True])["label_match"].startswith(
        "unverified")
