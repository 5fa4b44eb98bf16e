# One replica on an embedded SQLite file kept on a persistent volume. SQLite has one writer, so
# the old pod stops before the new one starts (Recreate).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - pvc.yaml
patches:
  - path: store.yaml
