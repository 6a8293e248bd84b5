# 4 cores per pod: the thread counts follow through the Downward API
# (limits.cpu). Memory grows with the batches in flight.
- op: replace
  path: /spec/template/spec/containers/0/resources
  value:
    requests: {cpu: "4", memory: 2Gi}
    limits: {cpu: "4", memory: 2Gi}
