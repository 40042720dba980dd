apiVersion: apps/v1
kind: Deployment
metadata:
  name: deft
spec:
  template:
    spec:
      nodeSelector:
        kubernetes.io/os: linux
        kubernetes.io/arch: amd64
        nvidia.com/gpu.present: "true"
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: deft
          # The CUDA context and cuDNN add several hundred MiB of host memory to the CPU image's RSS.
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
              nvidia.com/gpu: "1"
            limits:
              cpu: "2"
              memory: 2Gi
              nvidia.com/gpu: "1"
          # CUDA initialisation and cuDNN autotuning make the first (warm-up) call slower: up to 5 min.
          startupProbe:
            grpc:
              port: 50051
              service: deft.v1.Planner
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 60
