# Batch densification of a dataset on a shared volume, one shard per pod.
# Applied on its own (not part of the service):
#   kubectl apply -k deploy/k8s/jobs
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - dataset-pvc.yaml
  - densify-dataset.yaml
