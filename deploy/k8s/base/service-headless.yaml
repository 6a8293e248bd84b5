# Headless: DNS returns every ready pod's address, for client-side gRPC load
# balancing (e.g. grpc-go `dns:///wysiwyd-headless.<ns>.svc:50051` with the
# round_robin policy). Not scraped (its own component label), so Prometheus
# does not see each pod twice.
apiVersion: v1
kind: Service
metadata:
  name: wysiwyd-headless
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server-headless
spec:
  clusterIP: None
  # Only ready pods: a draining pod leaves DNS first.
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, protocol: TCP, appProtocol: grpc}
