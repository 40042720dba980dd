apiVersion: v1
kind: ServiceAccount
metadata:
  name: deft
  labels:
    app.kubernetes.io/name: deft
    app.kubernetes.io/component: planner
# The service talks to no Kubernetes API.
automountServiceAccountToken: false
