# A production-like overlay: its own namespace, a pinned image from a
# registry, 4-core pods and a wider autoscaling range. Patches are JSON 6902
# (explicit paths), so the result is unambiguous to read.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: wysiwyd
resources:
  - namespace.yaml
  - ../../base
images:
  - name: wysiwyd
    newName: registry.example.com/wysiwyd
    newTag: "0.1.0"
patches:
  - target: {group: apps, version: v1, kind: Deployment, name: wysiwyd}
    path: deployment-4-cores.yaml
  - target: {group: autoscaling, version: v2, kind: HorizontalPodAutoscaler, name: wysiwyd}
    path: hpa-range.yaml
