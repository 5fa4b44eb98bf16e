# The causalnav service: one Deployment (REST on 8080, gRPC on 50051) and its Service.
# Overlays choose the store: `single` (one replica, SQLite on a volume) or `replicated`
# (several replicas on PostgreSQL). Tokens come from the Secret `causalnav-tokens`, created out
# of band (deploy/README.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/name: causalnav
    includeSelectors: true
resources:
  - deployment.yaml
  - service.yaml
