# The replicas' gRPC endpoint (port 50051). Act sessions (ActStream) stay on the replica
# that opened them; unary calls may land on any replica.
apiVersion: v1
kind: Service
metadata:
  name: firl
  labels:
    app.kubernetes.io/name: firl-cluster
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: firl-cluster
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
