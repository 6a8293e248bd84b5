# Voluntary disruptions (node drains, upgrades) take one pod at a time.
# maxUnavailable rather than minAvailable so a one-replica deployment can
# still be drained.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: wysiwyd
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: wysiwyd
      app.kubernetes.io/component: server
