# firl replicas sharing one library in etcd (etcd.yaml): any replica answers any call, a new
# controller acts on every replica within a second, and a fit runs once (claimed under the
# replica's etcd lease; another replica takes it over if this one dies). No volume: nothing
# a replica keeps is needed by the library.
# Image: built from the repository root with `docker build -f deploy/Dockerfile -t firl .`
apiVersion: apps/v1
kind: Deployment
metadata:
  name: firl
  labels:
    app.kubernetes.io/name: firl-cluster
spec:
  replicas: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: firl-cluster
  template:
    metadata:
      labels:
        app.kubernetes.io/name: firl-cluster
    spec:
      # SIGTERM starts the bounded shutdown (shutdown_grace_seconds, 10, plus at most one
      # second); the kubelet waits longer than that before SIGKILL.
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
          # grpc.health.v1: NOT_SERVING while starting or shutting down. Cut off from etcd,
          # the server as a whole ("") and the writing services report NOT_SERVING while
          # firl.v1.Acting stays SERVING (it acts from memory), so readiness checks Acting:
          # a whole-etcd outage does not take every replica out of the Service.
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
              service: firl.v1.Acting
            periodSeconds: 5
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
            - name: scratch
              mountPath: /var/lib/firl
            - name: config
              mountPath: /etc/firl/firl.toml
              subPath: firl.toml
              readOnly: true
            - name: tokens
              mountPath: /etc/firl/tokens
              readOnly: true
      volumes:
        - name: scratch
          emptyDir: {}
        - name: config
          configMap:
            name: firl-cluster-config
        - name: tokens
          secret:
            secretName: firl-tokens
            defaultMode: 0440
