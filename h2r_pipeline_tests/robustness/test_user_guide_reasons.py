"""The user guide explains every rejection reason and execution outcome, so they cannot drift."""

import re
from pathlib import Path

from h2r_pipeline.ingest import REJECTION_REASONS

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "user-guide.md"


def test_every_rejection_reason_has_a_row_in_the_user_guide():
    rows = set(re.findall(r"^\| `([a-z_]+)` \| .+ \|$", GUIDE.read_text(), flags=re.MULTILINE))
    missing = sorted(set(REJECTION_REASONS) - rows)
    assert not missing, f"{GUIDE}: no table row for rejection reason(s) {missing}"


def test_every_execution_outcome_has_a_row_in_the_user_guide():
    from h2r_pipeline.robot_imitation.execution import OUTCOMES

    rows = set(re.findall(r"^\| `([a-z_]+)` \| .+ \|$", GUIDE.read_text(), flags=re.MULTILINE))
    missing = sorted(set(OUTCOMES) - rows)
    assert not missing, f"{GUIDE}: no table row for execution outcome(s) {missing}"
