# DNS returns every ready pod's address: gRPC clients resolve dns:///deft-headless.<ns>.svc.cluster.local:50051
# and balance calls round robin over all of them (deploy/README.md). Only ready pods are listed, so a
# starting or draining pod receives no new calls.
apiVersion: v1
kind: Service
metadata:
  name: deft-headless
  labels:
    app.kubernetes.io/name: deft
    app.kubernetes.io/component: planner
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: deft
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
