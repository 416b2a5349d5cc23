"""Each engine's code location is the default location with only the executor swapped."""

import pytest

pytestmark = pytest.mark.scaleout

LOCATIONS = [("ray_defs", "dagster_ray", "h2r_ray"), ("celery_defs", "dagster_celery", "h2r_celery"),
             ("k8s_defs", "dagster_k8s", "h2r_k8s")]


@pytest.mark.parametrize(("module", "extra", "executor"), LOCATIONS)
def test_engine_location_keeps_every_asset_and_job_and_swaps_only_the_executor(
        module, extra, executor):
    pytest.importorskip(extra, reason="install the matching extra")
    import importlib

    from h2r_pipeline.definitions import defs as base

    location = importlib.import_module(f"h2r_pipeline.scaleout.{module}").defs
    base_keys = set(base.resolve_asset_graph().get_all_asset_keys())
    assert base_keys <= set(location.resolve_asset_graph().get_all_asset_keys())
    base_jobs = {j.name for j in base.resolve_all_job_defs()}
    jobs = {j.name: j for j in location.resolve_all_job_defs()}
    assert base_jobs <= set(jobs)
    assert jobs["video_batch_job"].executor_def.name == executor
    assert jobs["video_prep_job"].executor_def.name == executor
    # the DRL comparison runs on the engine with no code change
    assert jobs["drl_comparison_job"].executor_def.name == executor
    assert {s.name for s in base.sensors or []} <= {s.name for s in location.sensors or []}


def test_default_location_never_imports_an_engine():
    import subprocess
    import sys

    code = ("import sys, h2r_pipeline.definitions; "
            "print(sorted(m for m in ('ray', 'celery', 'dagster_ray', 'dagster_celery', "
            "'dagster_k8s', 'kubernetes') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
