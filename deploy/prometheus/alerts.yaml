# Alerts on the service's own metrics (names as in README.md). Checked by `promtool check rules`, and
# every metric and label they use is checked against a real server's /metrics by the tests.
groups:
  - name: deft
    rules:
      - alert: DeftNoReadyPods
        expr: sum(deft_ready{job="deft"}) < 1 or absent(deft_ready{job="deft"})
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: No DEFT pod is SERVING; cell controllers cannot plan.
      - alert: DeftSceneStoreDown
        expr: |
          min(deft_scene_store_up{job="deft"}) == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: A DEFT pod cannot reach the shared scene store; Plan/Validate with a scene_id and the scene RPCs answer UNAVAILABLE (inline scenes are served).
      - alert: DeftQueueFull
        expr: |
          sum(rate(deft_requests_total{job="deft",method="Plan",code="RESOURCE_EXHAUSTED"}[5m]))
            / sum(rate(deft_requests_total{job="deft",method="Plan"}[5m])) > 0.05
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: More than 5 % of Plan calls are refused with RESOURCE_EXHAUSTED; scale out or raise the HPA's maxReplicas.
      - alert: DeftPlanLatencyHigh
        expr: |
          histogram_quantile(0.99, sum by (le) (rate(deft_request_duration_seconds_bucket{job="deft",method="Plan"}[5m]))) > 2
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: Plan p99 latency above 2 s.
      - alert: DeftNoValidTrajectory
        expr: |
          sum(rate(deft_plans_total{job="deft",result="no_valid_trajectory"}[15m]))
            / sum(rate(deft_plans_total{job="deft"}[15m])) > 0.2
        for: 15m
        labels:
          severity: warning
        annotations:
          summary: More than 20 % of plans find no valid trajectory.
