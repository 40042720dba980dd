# CPU nodes: the image built from Dockerfile.
#   kubectl apply -k deploy/k8s/overlays/cpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: deft
resources:
  - ../../base
images:
  - name: deft
    newName: registry.example.com/robotics/deft
    newTag: "0.1.0"
patches:
  - path: nodes.yaml
