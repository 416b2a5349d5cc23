# DAGSTER_HOME for `make ui` / `make demo`. With no storage settings, Dagster keeps runs,
# event logs, schedules and compute logs under this folder (.dagster/storage, .dagster/logs).
telemetry:
  enabled: false
