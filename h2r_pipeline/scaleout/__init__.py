"""Scale-out: the same Definitions on Ray, Celery or Kubernetes, chosen by configuration.

Nothing here is imported by ``h2r_pipeline.definitions``: the default install never imports Ray,
Celery or the Kubernetes client. Each engine has its own code location that reuses every asset,
check, job, sensor and resource of ``h2r_pipeline.definitions.defs`` and only swaps the executor:

* ``h2r_pipeline.scaleout.ray_defs:defs``    - steps as Ray jobs, RL training as a Pipes Ray job
* ``h2r_pipeline.scaleout.celery_defs:defs`` - steps as Celery tasks on a Redis broker
* ``h2r_pipeline.scaleout.k8s_defs:defs``    - steps as Kubernetes Jobs (needs a cluster)

``engines`` builds the executor and run configuration (plain dicts, no engine imports);
``local`` starts loopback services for tests and trials; ``rl_job`` is the Pipes entry point
that runs inside a Ray job. See docs/scaling-out.md.
"""
