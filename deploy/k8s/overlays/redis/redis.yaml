# The shared scene store: Redis 7, one pod, its append-only file on a persistent volume. Planning pods
# reach it at redis://deft-redis:6379 (the Secret's url); the password is the Secret's too.
apiVersion: v1
kind: Service
metadata:
  name: deft-redis
  labels:
    app.kubernetes.io/name: deft-redis
spec:
  selector:
    app.kubernetes.io/name: deft-redis
  ports:
    - name: redis
      port: 6379
      targetPort: redis
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: deft-redis
  labels:
    app.kubernetes.io/name: deft-redis
spec:
  serviceName: deft-redis
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: deft-redis
  template:
    metadata:
      labels:
        app.kubernetes.io/name: deft-redis
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
      containers:
        - name: redis
          image: docker.io/library/redis:7.0.15
          args:
            - --requirepass
            - $(REDIS_PASSWORD)
            - --appendonly
            - "yes"
            - --appendfsync
            - always
            - --save
            - ""
            - --dir
            - /data
          env:
            - name: REDIS_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: deft-scene-store
                  key: password
          ports:
            - name: redis
              containerPort: 6379
          readinessProbe:
            tcpSocket:
              port: redis
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: redis
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: 100m
              memory: 128Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 1Gi
