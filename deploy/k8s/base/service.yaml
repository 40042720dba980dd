# One virtual IP for the service. kube-proxy balances *connections*, and a gRPC client keeps one
# HTTP/2 connection for all its calls: behind this Service a client sticks to one pod. Use it with a
# gRPC-aware proxy or mesh (which balances calls), or for few, short-lived clients; otherwise use the
# headless Service with client-side round robin (deploy/README.md).
apiVersion: v1
kind: Service
metadata:
  name: deft
  labels:
    app.kubernetes.io/name: deft
    app.kubernetes.io/component: planner
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: deft
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
    - name: metrics
      port: 9090
      targetPort: metrics
      protocol: TCP
      appProtocol: http
