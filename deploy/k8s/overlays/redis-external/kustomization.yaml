# Every replica on one shared scene store: a Redis 7 outside the cluster (a managed Redis). A scene put
# through any pod is planned in through every pod; the pods keep only a cache (docs/scenes.md). The
# store's address and password come from the Secret deft-scene-store, created first:
#   kubectl -n deft create secret generic deft-scene-store \
#     --from-literal=url=rediss://redis.example.com:6380/0 --from-literal=password='…'
#   (TLS with a private CA: add --from-file=ca.crt=ca.pem and set DEFT_SCENE_STORE_CA, below)
#   kubectl apply -k deploy/k8s/overlays/redis-external
# The Redis must keep acknowledged writes (appendonly yes, appendfsync always, or a replica WAIT policy
# of the provider's): a PutScene is answered after Redis answered.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: deft
resources:
  - ../cpu
patches:
  - path: scene-store.yaml
