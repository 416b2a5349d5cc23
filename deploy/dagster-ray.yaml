# Dagster instance for the Ray engine: copy to $DAGSTER_HOME/dagster.yaml.
#
# Each run is submitted as a Ray job (RayRunLauncher); inside it, h2r_pipeline.scaleout.ray_defs
# submits every step as a further Ray job through the same client. Start Ray from the project's
# activated venv (the jobs call `dagster`) and set RAY_ADDRESS to the dashboard URL of the head,
# e.g. http://127.0.0.1:8265. On more than one machine add the storage block of
# dagster-postgres.yaml: every Ray node must reach the run and event storage.
run_launcher:
  module: dagster_ray
  class: RayRunLauncher
  config:
    ray:                     # dagster-ray nests the launcher's settings under `ray:`
      address:
        env: RAY_ADDRESS
      num_cpus: 0            # the run worker only orchestrates; steps reserve the CPUs
      env_vars:              # copied from the launching process into every run job
        - H2R_DATA_ROOT
        - H2R_PROFILE
        - H2R_RAY_STEP_CPUS
        - H2R_RAY_STEP_GPUS

run_coordinator:
  module: dagster
  class: QueuedRunCoordinator
  config:
    max_concurrent_runs: 8

telemetry:
  enabled: false
