"""Engine settings and run configuration: plain dicts, no services needed."""

import pytest

from h2r_pipeline.scaleout import engines
from h2r_pipeline.scaleout.rl_job import TrainingRequest, actor_gpus, pick_best, wave_size

pytestmark = pytest.mark.scaleout


def test_ray_settings_read_the_cluster_and_step_resources_from_the_environment():
    s = engines.RaySettings.from_env({"RAY_ADDRESS": "http://head:8265",
                                      "H2R_RAY_STEP_CPUS": "2", "H2R_RAY_STEP_GPUS": "0.5"})
    cfg = engines.ray_executor_config(s)["ray"]
    assert cfg["address"] == "http://head:8265"
    assert cfg["num_cpus"] == 2.0 and cfg["num_gpus"] == 0.5
    assert "H2R_DATA_ROOT" in cfg["env_vars"]
    # without an address Ray finds the cluster itself (RAY_ADDRESS in the step's environment)
    assert "address" not in engines.ray_executor_config(engines.RaySettings.from_env({}))["ray"]


def test_h2r_ray_address_wins_over_ray_address():
    s = engines.RaySettings.from_env({"RAY_ADDRESS": "http://a:8265",
                                      "H2R_RAY_ADDRESS": "http://b:8265"})
    assert s.address == "http://b:8265"


def test_data_root_run_config_points_io_manager_and_paths_at_one_absolute_root(tmp_path):
    cfg = engines.data_root_run_config(tmp_path / "shared", profile="smoke")["resources"]
    assert cfg["io_manager"]["config"]["root"] == str((tmp_path / "shared").resolve())
    assert cfg["paths"] == cfg["io_manager"]
    assert cfg["profile"]["config"]["name"] == "smoke"


@pytest.mark.parametrize("uri", ["s3://bucket/h2r", "gs://bucket/h2r", "abfs://c@a/h2r"])
def test_an_object_store_data_root_is_a_clear_error(uri):
    with pytest.raises(ValueError, match="object-store URIs"):
        engines.data_root_run_config(uri)


def test_merge_run_config_merges_nested_sections_and_later_values_win():
    a = {"resources": {"paths": {"config": {"root": "/a"}}}, "ops": {"x": 1}}
    b = {"resources": {"io_manager": {"config": {"root": "/b"}}}, "ops": {"x": 2}}
    merged = engines.merge_run_config(a, b)
    assert set(merged["resources"]) == {"paths", "io_manager"} and merged["ops"] == {"x": 2}
    assert a["ops"] == {"x": 1}


def test_celery_worker_yaml_carries_the_executor_broker_and_backend():
    import yaml

    s = engines.CelerySettings(broker="redis://127.0.0.1:7000/0", backend="redis://127.0.0.1:7000/1")
    doc = yaml.safe_load(engines.celery_worker_yaml(s))
    assert doc["execution"]["config"] == engines.celery_executor_config(s)


def test_seed_actors_start_in_waves_that_fit_the_free_cpus():
    assert wave_size(4, 1.0, 2.0) == 2
    assert wave_size(4, 1.0, 8.0) == 4
    assert wave_size(3, 1.5, 1.0) == 0  # nothing fits: the job fails instead of hanging
    assert wave_size(3, 0.0, 0.0) == 3


def test_actors_ask_for_a_gpu_only_where_the_cluster_has_one():
    req = TrainingRequest(action="reach", out_dir="/x")
    assert actor_gpus(req, 0.0) == 0.0 and actor_gpus(req, 4.0) == 1.0
    with pytest.raises(ValueError, match="GPUs"):
        actor_gpus(TrainingRequest(action="reach", out_dir="/x", gpus_per_seed=1.0), 0.0)


def test_training_request_round_trips_and_rejects_unknown_fields():
    req = TrainingRequest(action="pick", out_dir="/x", seeds=(3, 1), env_kwargs={"n_objects": 3})
    assert TrainingRequest.from_dict(req.to_dict()) == req
    with pytest.raises(ValueError, match="unknown fields n_seeds"):
        TrainingRequest.from_dict({**req.to_dict(), "n_seeds": 2})


def test_best_seed_is_the_highest_success_rate_then_return_then_lowest_seed():
    rows = [{"seed": 2, "success_rate": 0.5, "mean_return": 1.0},
            {"seed": 0, "success_rate": 0.5, "mean_return": 3.0},
            {"seed": 1, "success_rate": 0.5, "mean_return": 3.0}]
    assert pick_best(rows)["seed"] == 0
