# NVIDIA GPU nodes: the image built from Dockerfile.cuda (CUDA 13, cuDNN 9, DEFT_CUDA on), one GPU per
# pod. Needs the NVIDIA device plugin (or GPU operator) on the nodes.
#   kubectl apply -k deploy/k8s/overlays/gpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: deft
resources:
  - ../../base
images:
  - name: deft
    newName: registry.example.com/robotics/deft
    newTag: "0.1.0-cuda"
configMapGenerator:
  - name: deft-config
    behavior: merge
    literals:
      - DEFT_CUDA=true
      # A GPU runs large batches for the price of small ones: take more samples per call and queue more.
      - DEFT_MAX_BATCH=256
      - DEFT_QUEUE_CAPACITY=1024
      # The CPU only feeds the GPU and runs post-processing and validation.
      - DEFT_INTRA_THREADS=1
patches:
  - path: gpu.yaml
  - path: hpa.yaml
