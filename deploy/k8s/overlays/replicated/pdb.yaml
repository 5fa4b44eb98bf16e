apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: causalnav
spec:
  minAvailable: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: causalnav
