# Prometheus scrape configuration for the DEFT pods: Kubernetes pod discovery, keyed on the pod
# template's label and prometheus.io/* annotations (deploy/k8s/base/deployment.yaml), scraping the
# container port named `metrics` (GET /metrics, Prometheus text format). Merge the job into the
# `scrape_configs` of your prometheus.yml (with the Prometheus operator use podmonitor.yaml instead).
# Checked by `promtool check config` in deploy/tests/test_observability.py where promtool is installed.
global:
  scrape_interval: 15s
rule_files:
  - alerts.yaml
scrape_configs:
  - job_name: deft
    scrape_interval: 15s
    scrape_timeout: 5s
    metrics_path: /metrics
    kubernetes_sd_configs:
      - role: pod
        namespaces:
          names: [deft]
    relabel_configs:
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_name]
        regex: deft
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
        regex: "true"
        action: keep
      # One target per pod: its `metrics` container port (address podIP:9090).
      - source_labels: [__meta_kubernetes_pod_container_port_name]
        regex: metrics
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_path]
        regex: (.+)
        target_label: __metrics_path__
        action: replace
      # The labels the dashboard filters and groups by.
      - source_labels: [__meta_kubernetes_namespace]
        target_label: namespace
      - source_labels: [__meta_kubernetes_pod_name]
        target_label: pod
      - source_labels: [__meta_kubernetes_pod_node_name]
        target_label: node
