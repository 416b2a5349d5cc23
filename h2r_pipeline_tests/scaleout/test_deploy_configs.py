"""The deployment files in deploy/ load and validate against the schemas of what they configure."""

import shutil

import pytest
import yaml

from h2r_pipeline.scaleout.engines import DEPLOY_DIR, data_root_run_config

pytestmark = pytest.mark.scaleout

PG_ENV = {"DAGSTER_PG_HOST": "db", "DAGSTER_PG_DB": "dagster", "DAGSTER_PG_USERNAME": "dagster",
          "DAGSTER_PG_PASSWORD": "secret", "H2R_IMAGE": "registry/h2r:1", "RAY_ADDRESS":
          "http://127.0.0.1:8265"}


@pytest.fixture
def deploy_env(monkeypatch):
    for k, v in PG_ENV.items():
        monkeypatch.setenv(k, v)


def test_k8s_executor_config_validates_and_drives_the_k8s_location():
    pytest.importorskip("dagster_k8s", reason="pip install -e '.[k8s]'")
    import dagster as dg

    from h2r_pipeline.scaleout import k8s_defs
    from h2r_pipeline.scaleout.validate import validate_executor_yaml

    value = validate_executor_yaml(DEPLOY_DIR / "k8s-executor.yaml", "k8s")
    assert value["job_namespace"] == "h2r" and value["max_concurrent"] == 8
    job = k8s_defs.job("video_batch_job")
    assert job.executor_def.name == "h2r_k8s"
    resolved = dg.validate_run_config(job, data_root_run_config("/data"))
    assert resolved["execution"]["h2r_k8s"]["step_k8s_config"]["container_config"]["resources"]


def test_a_k8s_executor_config_with_a_wrong_field_is_rejected_naming_it(tmp_path):
    pytest.importorskip("dagster_k8s", reason="pip install -e '.[k8s]'")
    from h2r_pipeline.scaleout.validate import DeployConfigError, validate_executor_yaml

    doc = yaml.safe_load((DEPLOY_DIR / "k8s-executor.yaml").read_text())
    doc["execution"]["config"]["max_concurrent"] = "eight"
    doc["execution"]["config"]["gpu_count"] = 1
    bad = tmp_path / "k8s-executor.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(DeployConfigError, match="gpu_count"):
        validate_executor_yaml(bad, "k8s")


@pytest.mark.parametrize(("name", "extra"), [
    ("dagster-k8s.yaml", "dagster_k8s"),
    ("dagster-postgres.yaml", "dagster_postgres"),
    ("dagster-ray.yaml", "dagster_ray"),
    ("dagster-celery.yaml", "dagster_celery"),
])
def test_instance_yaml_validates_every_class_it_configures(tmp_path, deploy_env, name, extra):
    pytest.importorskip(extra, reason="install the matching extra")
    from h2r_pipeline.scaleout.validate import validate_instance_yaml

    # a dagster.yaml is read from its folder, as from DAGSTER_HOME
    home = tmp_path / "home"
    home.mkdir()
    shutil.copy(DEPLOY_DIR / name, home / "dagster.yaml")
    cfg = validate_instance_yaml(home / "dagster.yaml")
    assert cfg["telemetry"] == {"enabled": False}


def test_instance_yaml_whose_launcher_config_is_wrong_is_rejected(tmp_path, deploy_env):
    pytest.importorskip("dagster_ray", reason="pip install -e '.[ray]'")
    from h2r_pipeline.scaleout.validate import DeployConfigError, validate_instance_yaml

    doc = yaml.safe_load((DEPLOY_DIR / "dagster-ray.yaml").read_text())
    # dagster-ray nests its settings under `ray:`; flat settings are a common mistake
    doc["run_launcher"]["config"] = doc["run_launcher"]["config"]["ray"]
    (tmp_path / "dagster.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(DeployConfigError, match="RayRunLauncher"):
        validate_instance_yaml(tmp_path / "dagster.yaml")


def test_celery_worker_yaml_matches_the_celery_executor_schema(deploy_env, monkeypatch):
    pytest.importorskip("dagster_celery", reason="pip install -e '.[celery]'")
    from h2r_pipeline.scaleout.validate import validate_executor_yaml

    monkeypatch.setenv("H2R_CELERY_BROKER", "redis://127.0.0.1:6379/0")
    monkeypatch.setenv("H2R_CELERY_BACKEND", "redis://127.0.0.1:6379/1")
    value = validate_executor_yaml(DEPLOY_DIR / "celery-worker.yaml", "celery")
    assert value["broker"] == "redis://127.0.0.1:6379/0"
