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


def test_an_existing_batch_rendered_with_another_seed_is_refused(tmp_path):
    paths = DataPaths(tmp_path)
    ensure_batch(paths, "tiny", TINY)
    with pytest.raises(RuntimeError, match=r"tiny: .* generator seed\(s\) \[3\], the demo now uses 4"):
        ensure_batch(paths, "tiny", DemoBatch("", 2, 4, "standard", (160, 120), 1.0, "a test"))


def test_the_demo_evaluates_on_batches_no_committed_model_trained_on():
    from h2r_pipeline import splits
    from h2r_pipeline.demo import DEMO_BATCHES

    trained = [splits.read_trained_on(f"data/models/{m}/model.pt")
               for m in ("tsm_quick", "namer_quick", "video2command_quick")]
    for spec in DEMO_BATCHES:
        if spec.test_fraction == 0.0:
            continue  # the demo's training batch
        for rec in trained:
            reason = splits.video_overlap_reason(f"sample{spec.suffix}", "test", spec.seed, rec)
            assert reason is None, reason


def test_the_demo_reuses_every_baseline_and_comparison_partition_and_never_trains_them():
    from h2r_pipeline.definitions import defs
    from h2r_pipeline.demo import demo_steps

    steps = demo_steps("sample", "quick")
    for job_name, asset in (("baseline_policies_job", "baseline_policies"),
                            ("drl_comparison_job", "drl_comparison")):
        job = defs.resolve_job_def(job_name)
        mine = [s for s in steps if s["job"] == job_name]
        assert sorted(s["partition"] for s in mine) == sorted(
            job.partitions_def.get_partition_keys())
        assert all(s["run_config"]["ops"][asset]["config"]["allow_training"] is False
                   for s in mine)
    names = [s["job"] for s in steps]
    assert names.index("drl_comparison_report_job") > max(
        i for i, n in enumerate(names) if n == "drl_comparison_job")
    assert names.index("reevaluation_job") > names.index("drl_comparison_report_job")
