"""When the sensor takes a label-less folder as complete: a READY file, or no change for a while."""

import os
import time

from h2r_pipeline.defs.common import H2RPaths
from h2r_pipeline.defs.sensors import SETTLE_SECONDS, discover_batches, folder_state


def _paths(tmp_path) -> H2RPaths:
    return H2RPaths(root=str(tmp_path))


def test_folder_being_copied_in_waits_until_nothing_changed_for_the_settle_time(tmp_path):
    batch = tmp_path / "raw" / "phone_day1"
    batch.mkdir(parents=True)
    (batch / "a.mp4").write_bytes(b"first video")
    t0 = time.time()
    ready, waiting = discover_batches(_paths(tmp_path), now=t0)
    assert ready == [] and "waiting until 60 s without change" in waiting["phone_day1"]
    # cp -p / rsync -a keep the source's old mtime: a late file with an old mtime still counts
    # (its status-change time is now), and so does a hidden temporary file of the copy
    late = batch / "b.mp4"
    late.write_bytes(b"second video")
    os.utime(late, (t0 - 3600, t0 - 3600))
    (batch / ".c.mp4.partial").write_bytes(b"third, in progress")
    assert discover_batches(_paths(tmp_path), now=t0 + SETTLE_SECONDS / 2)[0] == []
    # once every entry has been quiet for the settle time the folder is a batch
    later = time.time() + SETTLE_SECONDS + 1
    assert discover_batches(_paths(tmp_path), now=later) == (["phone_day1"], {})


def test_folder_complete_from_the_start_is_taken_at_once_with_a_ready_marker(tmp_path):
    batch = tmp_path / "raw" / "lab_day3"
    batch.mkdir(parents=True)
    (batch / "take 1.mov").write_bytes(b"video")
    (batch / "READY").touch()
    assert discover_batches(_paths(tmp_path)) == (["lab_day3"], {})


def test_folder_that_was_complete_before_the_sensor_looked_needs_no_marker(tmp_path):
    batch = tmp_path / "raw" / "old_batch"
    batch.mkdir(parents=True)
    (batch / "clip.mp4").write_bytes(b"video")
    assert folder_state(batch, now=time.time() + 2 * SETTLE_SECONDS) is None


def test_empty_folders_and_bad_names_are_not_batches_and_say_why(tmp_path):
    raw = tmp_path / "raw"
    (raw / "empty").mkdir(parents=True)
    (raw / "bad name!").mkdir()
    (raw / "bad name!" / "READY").touch()
    ready, waiting = discover_batches(_paths(tmp_path), now=time.time() + 3600)
    assert ready == [] and waiting["empty"] == "empty"
    assert waiting["bad name!"].startswith("not a batch name")
