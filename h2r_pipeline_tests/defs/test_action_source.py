"""Which source a batch's actions come from: physical cues for recorded footage run with the
pretrained hand models, the TSM for rendered batches or the renders' detector."""

import dagster as dg
import pytest

from h2r_pipeline.defs.object_backends import RENDERED_BATCH_MARKER, resolve_action_source


def test_recorded_footage_is_physical_and_rendered_batches_keep_the_tsm(tmp_path):
    recorded = tmp_path / "phone"
    recorded.mkdir()
    rendered = tmp_path / "synth"
    rendered.mkdir()
    (rendered / RENDERED_BATCH_MARKER).write_text("{}")
    assert resolve_action_source("auto", recorded) == "physical"
    assert resolve_action_source("auto", rendered) == "tsm"
    # the physical path follows the landmark hands: another detector keeps the TSM
    assert resolve_action_source("auto", recorded, "classical") == "tsm"
    assert resolve_action_source("auto", rendered, "landmarks") == "physical"
    assert resolve_action_source("tsm", recorded) == "tsm"
    assert resolve_action_source("physical", rendered) == "physical"
    with pytest.raises(dg.Failure, match="unknown action source 'vlm'"):
        resolve_action_source("vlm", recorded)
