# The bearer tokens file (hashes only, never tokens). Make the real one from lines printed by
# `firl token create --role reader|instructor|operator --label NAME`:
#   kubectl create secret generic firl-tokens --from-file=tokens=./tokens \
#     --dry-run=client -o yaml | kubectl apply -f -
# As committed it holds no token, and firl serve refuses to start on it ("no tokens: add lines
# from `firl token create --role R`"): access control fails closed until tokens are added.
apiVersion: v1
kind: Secret
metadata:
  name: firl-tokens
  labels:
    app.kubernetes.io/name: firl
type: Opaque
stringData:
  tokens: |
    # <role> <hex sha256 of the token> <label>, one line per token (firl token create).
