# Prometheus Operator scrape config (CRD monitoring.coreos.com/v1): /metrics
# on the ClusterIP Service's http port, every pod behind it.
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: wysiwyd
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: wysiwyd
      app.kubernetes.io/component: server
  endpoints:
    - port: http
      path: /metrics
      interval: 15s
      scrapeTimeout: 10s
