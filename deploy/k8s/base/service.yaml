apiVersion: v1
kind: Service
metadata:
  name: causalnav
spec:
  ports:
    - name: rest
      port: 8080
      targetPort: rest
    - name: grpc
      port: 50051
      targetPort: grpc
      # gRPC is HTTP/2: balancers that read this route per request, not per connection.
      appProtocol: kubernetes.io/h2c
