# Dagster instance inside a Kubernetes cluster (the Dagster Helm chart writes an equivalent
# one): each run is a Kubernetes Job (K8sRunLauncher); h2r_pipeline.scaleout.k8s_defs runs
# each step as a further Job (deploy/k8s-executor.yaml). Storage must be Postgres.
run_launcher:
  module: dagster_k8s
  class: K8sRunLauncher
  config:
    job_namespace: h2r
    job_image:
      env: H2R_IMAGE                  # the image built from deploy/Dockerfile
    image_pull_policy: IfNotPresent
    service_account_name: dagster
    instance_config_map: dagster-instance   # a ConfigMap holding this file
    postgres_password_secret: dagster-postgresql-secret
    dagster_home: /opt/dagster/dagster_home
    load_incluster_config: true
    env_vars:
      - H2R_DATA_ROOT=/data
      - H2R_PROFILE=paper
    volume_mounts:
      - name: h2r-data
        mountPath: /data
    volumes:
      - name: h2r-data
        persistentVolumeClaim:
          claimName: h2r-data          # ReadWriteMany: every step pod writes the warehouse

run_coordinator:
  module: dagster
  class: QueuedRunCoordinator
  config:
    max_concurrent_runs: 16

storage:
  postgres:
    postgres_db:
      hostname:
        env: DAGSTER_PG_HOST
      port: 5432
      db_name:
        env: DAGSTER_PG_DB
      username:
        env: DAGSTER_PG_USERNAME
      password:
        env: DAGSTER_PG_PASSWORD

telemetry:
  enabled: false
