# Voluntary disruptions (node drains, upgrades) take one pod at a time; with minReplicas 2 one stays.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: deft
  labels:
    app.kubernetes.io/name: deft
    app.kubernetes.io/component: planner
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: deft
