# Every replica on one shared scene store, run in the cluster: a one-pod Redis 7 StatefulSet with its
# data on a volume (append-only file, fsync before each answer: no acknowledged PutScene is lost when
# Redis restarts). A scene put through any pod is planned in through every pod (docs/scenes.md). The
# password comes from the Secret deft-scene-store, which also holds the URL the pods use, created
# first:
#   kubectl -n deft create secret generic deft-scene-store \
#     --from-literal=url=redis://deft-redis:6379/0 --from-literal=password="$(openssl rand -hex 24)"
#   kubectl apply -k deploy/k8s/overlays/redis
# A store outside the cluster: deploy/k8s/overlays/redis-external (the same pods, no StatefulSet).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: deft
resources:
  - ../redis-external
  - redis.yaml
