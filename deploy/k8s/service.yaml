# The gRPC endpoint inside the cluster (port 50051, plaintext HTTP/2 unless the [tls] keys are
# set), and the headless Service that gives the StatefulSet's pod its stable name.
apiVersion: v1
kind: Service
metadata:
  name: firl
  labels:
    app.kubernetes.io/name: firl
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: firl
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
---
apiVersion: v1
kind: Service
metadata:
  name: firl-headless
  labels:
    app.kubernetes.io/name: firl
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: firl
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
