# The DEFT planning service on Kubernetes: the parts every node kind shares. Apply an overlay, not this:
#   kubectl apply -k deploy/k8s/overlays/cpu     (or overlays/gpu)
# Rendered and validated in CI without a cluster by deploy/validate.py.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - serviceaccount.yaml
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - hpa.yaml
  - pdb.yaml
# `deft serve` configuration (every flag has a DEFT_* variable; `deft serve --help`). The generated name
# carries a hash of the data, so a change rolls the pods.
configMapGenerator:
  - name: deft-config
    literals:
      - DEFT_MAX_BATCH=64
      - DEFT_QUEUE_CAPACITY=256
      - DEFT_DEFAULT_SAMPLES=8
      # 0: one ONNX Runtime thread per CPU of the container's limit (the cgroup quota is honoured).
      - DEFT_INTRA_THREADS=0
      - DEFT_MAX_MESSAGE_BYTES=4194304
      - DEFT_LOG_JSON=true
      # terminationGracePeriodSeconds (deployment.yaml) = preStop sleep 5 + this 20 + 5 margin.
      - DEFT_DRAIN_SECONDS=20
      - RUST_LOG=info
