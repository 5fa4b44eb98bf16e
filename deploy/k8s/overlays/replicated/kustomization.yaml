# Several replicas on one PostgreSQL database (URL in the Secret `causalnav-postgres`, key `url`).
# Every replica serves queries and runs one job worker; jobs are claimed with a lease, so each
# runs once. Rolling updates keep every replica but one serving.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - pdb.yaml
patches:
  - path: store.yaml
