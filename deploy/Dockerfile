# Image for the Kubernetes deployment (and for Ray or Celery worker nodes): the project, its
# pinned dependencies and the scale-out extras. PyPI's torch wheels carry their CUDA libraries,
# so the same image runs on CPU nodes and on GPU nodes with the NVIDIA container runtime.
#
#   docker build -f deploy/Dockerfile -t REGISTRY/h2r-pipeline:TAG .
#   docker push REGISTRY/h2r-pipeline:TAG
#
# The code server of the k8s location (Helm chart: dagster-user-deployments):
#   dagster code-server start -h 0.0.0.0 -p 4000 -m h2r_pipeline.scaleout.k8s_defs
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    DAGSTER_HOME=/opt/dagster/dagster_home \
    H2R_DATA_ROOT=/data \
    H2R_K8S_EXECUTOR_CONFIG=/opt/h2r/deploy/k8s-executor.yaml

WORKDIR /opt/h2r
# dependencies first, so that code edits do not reinstall them
COPY pyproject.toml setup.cfg README.md ./
COPY h2r_pipeline/__init__.py h2r_pipeline/__init__.py
RUN pip install --upgrade "pip>=24" && pip install -e ".[k8s,ray,celery]"

COPY h2r_pipeline ./h2r_pipeline
COPY deploy ./deploy
COPY workspace.yaml ./
RUN pip install --no-deps -e . && mkdir -p "$DAGSTER_HOME" /data \
    && python -c "import h2r_pipeline.scaleout.k8s_defs"

EXPOSE 4000
CMD ["dagster", "code-server", "start", "-h", "0.0.0.0", "-p", "4000", "-m", "h2r_pipeline.scaleout.k8s_defs"]
