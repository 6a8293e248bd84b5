# Cluster IP for HTTP clients, Prometheus and gRPC clients that balance per
# connection. Long-lived gRPC channels stick to one pod through it: clients
# that want per-call balancing use the headless Service.
apiVersion: v1
kind: Service
metadata:
  name: wysiwyd
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, protocol: TCP, appProtocol: grpc}
    - {name: http, port: 8080, targetPort: http, protocol: TCP, appProtocol: http}
