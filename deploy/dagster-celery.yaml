# Dagster instance for the Celery engine: copy to $DAGSTER_HOME/dagster.yaml.
#
# Runs start as local run workers (the default launcher; dagster-celery's own run launcher is
# not used); h2r_pipeline.scaleout.celery_defs sends every step to the Celery workers through
# the broker in H2R_CELERY_BROKER. Workers on other machines need the storage block of
# dagster-postgres.yaml and the same H2R_DATA_ROOT mounted at the same path.
run_coordinator:
  module: dagster
  class: QueuedRunCoordinator
  config:
    max_concurrent_runs: 8

telemetry:
  enabled: false
