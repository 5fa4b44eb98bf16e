# TLS on both listeners (docs/design.md §5.3): the certificate and key come from the Secret
# `causalnav-tls` (type kubernetes.io/tls), mounted read-only; the probes switch to HTTPS (the
# kubelet does not verify the certificate). Add `tls.client-ca` to the Secret and uncomment the
# last env entry for mutual TLS on gRPC.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: deployment.yaml
