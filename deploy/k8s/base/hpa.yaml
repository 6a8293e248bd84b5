# Scales on CPU and on frames in flight per pod. Two cores saturate at about
# 4 frames in flight (README "Performance": 27 frames/s at 4, and more only
# queues), so the target is 3 per pod. wysiwyd_in_flight_frames comes from
# the custom metrics API (prometheus-adapter; the rule is in
# deploy/k8s/README.md). Without the adapter the HPA still scales on CPU.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: wysiwyd
  labels:
    app.kubernetes.io/name: wysiwyd
    app.kubernetes.io/component: server
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: wysiwyd
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
    - type: Pods
      pods:
        metric: {name: wysiwyd_in_flight_frames}
        target: {type: AverageValue, averageValue: "3"}
  behavior:
    scaleUp:
      # A new pod needs its model warm-up before it helps: add at most 2 a minute.
      stabilizationWindowSeconds: 0
      policies:
        - {type: Pods, value: 2, periodSeconds: 60}
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - {type: Pods, value: 1, periodSeconds: 60}
