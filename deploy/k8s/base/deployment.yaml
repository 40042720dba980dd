apiVersion: apps/v1
kind: Deployment
metadata:
  name: deft
  labels:
    app.kubernetes.io/name: deft
    app.kubernetes.io/component: planner
spec:
  # No `replicas`: the HorizontalPodAutoscaler (hpa.yaml) owns the count; a replicas field here would
  # reset it on every apply.
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: deft
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: deft
        app.kubernetes.io/component: planner
      annotations:
        # For the annotation-driven scrape job in deploy/prometheus/scrape-config.yaml.
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      serviceAccountName: deft
      automountServiceAccountToken: false
      # preStop sleep (5 s: endpoints and client-side balancers drop the pod while it still serves)
      # + DEFT_DRAIN_SECONDS (20 s: in-flight calls finish, new ones get UNAVAILABLE and are retried
      # elsewhere) + 5 s margin. deploy/validate.py checks the sum.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: deft
      containers:
        - name: deft
          image: deft
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          envFrom:
            - configMapRef:
                name: deft-config
          env:
            - name: DEFT_LISTEN
              value: "0.0.0.0:50051"
            - name: DEFT_METRICS_LISTEN
              value: "0.0.0.0:9090"
          # Measured (runtime tree, tiny model): 42 MiB RSS idle, 46 MiB at batch 64 and 32 calls in
          # flight. The engine is CPU-bound and uses every CPU of its limit: whole CPUs, requests =
          # limits (Guaranteed QoS, no CFS throttling surprises, static CPU manager can pin them).
          # Re-measure with the shipped model (its weights and activations add to the RSS).
          resources:
            requests:
              cpu: "2"
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 256Mi
          # grpc.health.v1: NOT_SERVING until the model is loaded and warmed up, SERVING after,
          # NOT_SERVING while draining.
          startupProbe:
            grpc:
              port: 50051
              service: deft.v1.Planner
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
              service: deft.v1.Planner
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # The whole server; 3 × 10 s ≥ the drain period, so a draining pod is not restarted.
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
