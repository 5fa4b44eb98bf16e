# The replicated overlay with TLS on both listeners (the `tls` component).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../replicated
components:
  - ../../components/tls
