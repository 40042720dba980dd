# For the Prometheus operator (monitoring.coreos.com CRDs): the same scrape as scrape-config.yaml.
# Not part of the kustomize base (clusters without the operator lack the CRD); apply it next to it:
#   kubectl apply -n deft -f deploy/prometheus/podmonitor.yaml
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: deft
  labels:
    app.kubernetes.io/name: deft
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: deft
  podMetricsEndpoints:
    - port: metrics
      path: /metrics
      interval: 15s
      scrapeTimeout: 5s
      relabelings:
        - sourceLabels: [__meta_kubernetes_pod_node_name]
          targetLabel: node
