# One firl server with its database on a persistent volume. One replica: the embedded
# database (sled) has a single writer, so the pod is the unit of state; the volume claim keeps
# skills, tasks, demonstrations and controllers across restarts and rescheduling.
# Image: built from the repository root with `docker build -f deploy/Dockerfile -t firl .`
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: firl
  labels:
    app.kubernetes.io/name: firl
spec:
  serviceName: firl-headless
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: firl
  template:
    metadata:
      labels:
        app.kubernetes.io/name: firl
    spec:
      # SIGTERM starts the bounded shutdown (shutdown_grace_seconds in the ConfigMap, 10,
      # plus at most one second); the kubelet waits longer than that before SIGKILL.
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: firl
          image: firl:latest
          imagePullPolicy: IfNotPresent
          args: ["serve", "--config", "/etc/firl/firl.toml"]
          # The image's ENV sets FIRL_LISTEN, FIRL_DATA_DIR and FIRL_TOKENS_FILE, which take
          # precedence over the config file; these match the ConfigMap.
          env:
            - name: FIRL_LISTEN
              value: "0.0.0.0:50051"
            - name: FIRL_DATA_DIR
              value: /var/lib/firl/data
            - name: FIRL_TOKENS_FILE
              value: /etc/firl/tokens/tokens
            - name: FIRL_JSON_LOGS
              value: "true"
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
          # grpc.health.v1 (open without a token): NOT_SERVING while starting and shutting down.
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/firl
            - name: config
              mountPath: /etc/firl/firl.toml
              subPath: firl.toml
              readOnly: true
            - name: tokens
              mountPath: /etc/firl/tokens
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: firl-config
        - name: tokens
          secret:
            secretName: firl-tokens
            defaultMode: 0440
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
