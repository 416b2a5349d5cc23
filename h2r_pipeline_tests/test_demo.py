"""Tests of the demo's batch rendering (demo.py): a child process, and failures that say so."""

import pandas as pd
import pytest

from h2r_pipeline.demo import DemoBatch, ensure_batch
from h2r_pipeline.settings import DataPaths

TINY = DemoBatch("", 2, 3, "standard", (160, 120), 1.0, "a test")


def test_a_missing_batch_is_rendered_in_a_child_process_and_then_kept(tmp_path, capsys):
    paths = DataPaths(tmp_path)
    ensure_batch(paths, "tiny", TINY)
    ann = pd.read_csv(paths.batch_dir("tiny") / "annotations.csv")
    assert len(ann) == 2 and set(ann["split"]) == {"test"}
    assert all((paths.batch_dir("tiny") / f).is_file() for f in ann["file"])
    assert "rendered 2 videos" in capsys.readouterr().out
    ensure_batch(paths, "tiny", TINY)
    assert "(exists)" in capsys.readouterr().out


def test_a_failed_render_names_the_batch_and_its_folder(tmp_path):
    blocker = tmp_path / "root"
    blocker.write_text("a file where the data folder should be")
    with pytest.raises(RuntimeError, match="rendering batch tiny into .*root.*failed"):
        ensure_batch(DataPaths(blocker), "tiny", TINY)
