# firl serve's config inside the cluster: only what differs from the defaults documented in
# deploy/firl.toml (every key there is optional). Mounted at /etc/firl/firl.toml.
apiVersion: v1
kind: ConfigMap
metadata:
  name: firl-config
  labels:
    app.kubernetes.io/name: firl
data:
  firl.toml: |
    # Listen on the pod's interfaces; tokens are required (the Secret firl-tokens).
    listen = "0.0.0.0:50051"
    data_dir = "/var/lib/firl/data"
    # The StatefulSet's terminationGracePeriodSeconds (20) stays above this plus one second.
    shutdown_grace_seconds = 10

    [auth]
    tokens_file = "/etc/firl/tokens/tokens"
