# GPUs are few: fewer replicas, each with a larger share of the load.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: deft
spec:
  maxReplicas: 4
