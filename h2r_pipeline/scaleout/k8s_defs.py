"""The pipeline on Kubernetes: every step a Kubernetes Job running the project's image.

The executor block is ``deploy/k8s-executor.yaml`` (or the file named by
``H2R_K8S_EXECUTOR_CONFIG``); the run launcher and Postgres storage are in
``deploy/dagster-k8s.yaml``; the image is built from ``deploy/Dockerfile``. Nothing here can
run without a cluster; CI checks that the configuration loads and validates.
"""

from __future__ import annotations

import os

import dagster as dg
from dagster_k8s import k8s_job_executor

from h2r_pipeline.scaleout.engines import DEPLOY_DIR, load_executor_yaml
from h2r_pipeline.scaleout.wiring import definitions_on

EXECUTOR_CONFIG_PATH = os.environ.get("H2R_K8S_EXECUTOR_CONFIG",
                                      str(DEPLOY_DIR / "k8s-executor.yaml"))

h2r_k8s_executor = k8s_job_executor.configured(load_executor_yaml(EXECUTOR_CONFIG_PATH),
                                               name="h2r_k8s")

defs = definitions_on(h2r_k8s_executor)


def job(name: str = "video_batch_job") -> dg.JobDefinition:
    return defs.resolve_job_def(name)
