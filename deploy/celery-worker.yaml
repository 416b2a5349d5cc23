# Config of a Celery worker: `dagster-celery worker start -A dagster_celery.app -y deploy/celery-worker.yaml`.
# The block must match the executor's (h2r_pipeline.scaleout.celery_defs reads the same variables).
execution:
  config:
    broker:
      env: H2R_CELERY_BROKER     # e.g. redis://127.0.0.1:6379/0
    backend:
      env: H2R_CELERY_BACKEND    # e.g. redis://127.0.0.1:6379/1
