# The wysiwyd service: Deployment, Services, autoscaling, disruption budget,
# scrape config. Labels are written in each manifest (no commonLabels), so
# what the files say is what gets applied. deploy/k8s/README.md explains it.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - hpa.yaml
  - pdb.yaml
  - servicemonitor.yaml
