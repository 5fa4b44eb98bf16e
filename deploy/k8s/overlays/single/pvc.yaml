apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: causalnav-data
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 20Gi
