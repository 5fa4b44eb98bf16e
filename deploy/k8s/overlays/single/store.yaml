apiVersion: apps/v1
kind: Deployment
metadata:
  name: causalnav
spec:
  replicas: 1
  strategy:
    type: Recreate
  template:
    spec:
      containers:
        - name: causalnav
          env:
            - name: DATABASE_URL
              value: sqlite:/var/lib/causalnav/causalnav.db
            - name: CAUSALNAV_WORKERS
              value: "1"
          volumeMounts:
            - name: data
              mountPath: /var/lib/causalnav
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: causalnav-data
