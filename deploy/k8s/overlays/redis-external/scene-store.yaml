# `deft serve --scene-store redis`: the URL from the Secret (no credentials in it: the password is the
# mounted file), the Secret's keys mounted read-only.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: deft
spec:
  template:
    spec:
      containers:
        - name: deft
          env:
            - name: DEFT_SCENE_STORE
              value: redis
            - name: DEFT_SCENE_STORE_URL
              valueFrom:
                secretKeyRef:
                  name: deft-scene-store
                  key: url
            - name: DEFT_SCENE_STORE_PASSWORD_FILE
              value: /etc/deft/scene-store/password
            # TLS to the store with a private CA (the Secret's ca.crt; a rediss:// URL):
            # - name: DEFT_SCENE_STORE_CA
            #   value: /etc/deft/scene-store/ca.crt
          volumeMounts:
            - name: scene-store
              mountPath: /etc/deft/scene-store
              readOnly: true
      volumes:
        - name: scene-store
          secret:
            secretName: deft-scene-store
            defaultMode: 0444
