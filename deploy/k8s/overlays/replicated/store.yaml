apiVersion: apps/v1
kind: Deployment
metadata:
  name: causalnav
spec:
  replicas: 3
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    spec:
      containers:
        - name: causalnav
          env:
            - name: DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: causalnav-postgres
                  key: url
            - name: CAUSALNAV_WORKERS
              value: "1"
            - name: CAUSALNAV_LEASE_SECONDS
              value: "30"
