# Executor of h2r_pipeline.scaleout.k8s_defs: every step of a run is a Kubernetes Job.
# Validated in CI against dagster-k8s's schema
# (python -m h2r_pipeline.scaleout.validate deploy/k8s-executor.yaml).
execution:
  config:
    job_namespace: h2r
    # job_image left out: steps use the image of their run pod (deploy/Dockerfile)
    image_pull_policy: IfNotPresent
    max_concurrent: 8                 # step pods per run
    env_vars:
      - H2R_DATA_ROOT=/data
      - H2R_PROFILE=paper
    volume_mounts:
      - name: h2r-data
        mountPath: /data
    volumes:
      - name: h2r-data
        persistentVolumeClaim:
          claimName: h2r-data
    step_k8s_config:                  # every step: the video and action assets on CPU
      container_config:
        resources:
          requests: {cpu: "2", memory: 4Gi}
          limits: {cpu: "4", memory: 8Gi}
    per_step_k8s_config:              # steps that train or run networks get a GPU node
      tsm_model:
        container_config:
          resources:
            limits: {nvidia.com/gpu: 1}
        pod_spec_config:
          node_selector: {h2r/accelerator: gpu}
          tolerations:
            - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
    tag_concurrency_limits:
      - key: h2r/gpu
        limit: 4
