# Run, event-log and schedule storage in Postgres (pip install -e .[celery] or .[k8s] brings
# dagster-postgres). Merge this block into any dagster.yaml in deploy/ when the launcher, the
# daemon, the webserver and the workers are not all on one machine.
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
