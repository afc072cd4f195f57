# firl serve's config for the replicas: only what differs from the defaults documented in
# deploy/firl.toml. Mounted at /etc/firl/firl.toml.
apiVersion: v1
kind: ConfigMap
metadata:
  name: firl-cluster-config
  labels:
    app.kubernetes.io/name: firl-cluster
data:
  firl.toml: |
    # Listen on the pod's interfaces; tokens are required (the Secret firl-tokens).
    listen = "0.0.0.0:50051"
    # Only per-replica scratch: the library (and the session keys) live in etcd.
    data_dir = "/var/lib/firl/data"
    # The Deployment's terminationGracePeriodSeconds (20) stays above this plus one second.
    shutdown_grace_seconds = 10

    [auth]
    tokens_file = "/etc/firl/tokens/tokens"

    [etcd]
    # The StatefulSet's members by their stable names (the headless Service etcd).
    endpoints = ["http://etcd-0.etcd:2379", "http://etcd-1.etcd:2379", "http://etcd-2.etcd:2379"]
    prefix = "firl"
