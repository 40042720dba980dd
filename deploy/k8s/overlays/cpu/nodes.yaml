# Linux x86-64 nodes (the image is built for linux/amd64; build it for arm64 too to drop the arch).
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
