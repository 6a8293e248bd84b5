# The namespace enforces Pod Security "restricted": a pod that loosens any
# of the base's security fields is refused at admission.
apiVersion: v1
kind: Namespace
metadata:
  name: wysiwyd
  labels:
    pod-security.kubernetes.io/enforce: restricted
    pod-security.kubernetes.io/enforce-version: latest
