# kubectl apply -k deploy/k8s-cluster: firl replicas (a Deployment) sharing one library in a
# 3-member etcd (a StatefulSet), behind one Service. The replicas read the bearer tokens from
# the Secret firl-tokens: make it as deploy/k8s/secret.yaml says (or apply that file and add
# tokens to it).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - etcd.yaml
  - deployment.yaml
  - service.yaml
