# The engine is CPU-bound, so CPU utilization (of the requests) tracks load. Scale up quickly, down
# slowly: a pod that goes away drains for up to 30 s and its clients reconnect.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: deft
  labels:
    app.kubernetes.io/name: deft
    app.kubernetes.io/component: planner
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: deft
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
