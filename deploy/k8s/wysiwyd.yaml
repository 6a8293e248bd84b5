# Deployment + Service for wysiwyd. Probes use the HTTP endpoints; Prometheus
# scrapes /metrics. terminationGracePeriodSeconds exceeds the drain timeout so
# in-flight frames finish after SIGTERM.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: wysiwyd
  labels: {app: wysiwyd}
spec:
  replicas: 1
  selector:
    matchLabels: {app: wysiwyd}
  template:
    metadata:
      labels: {app: wysiwyd}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: wysiwyd
          image: wysiwyd:latest
          args: ["serve"]
          env:
            - {name: WYSIWYD_DRAIN_TIMEOUT_S, value: "20"}
            - {name: WYSIWYD_IFST_THREADS, value: "2"}
            - {name: WYSIWYD_MDCNET_THREADS, value: "2"}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: http, containerPort: 8080}
          readinessProbe:
            httpGet: {path: /health/ready, port: http}
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            httpGet: {path: /health/live, port: http}
            periodSeconds: 10
          startupProbe:
            httpGet: {path: /health/ready, port: http}
            periodSeconds: 2
            failureThreshold: 60
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {memory: 2Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: wysiwyd
  labels: {app: wysiwyd}
spec:
  selector: {app: wysiwyd}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: grpc}
    - {name: http, port: 8080, targetPort: http}
