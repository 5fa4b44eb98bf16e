apiVersion: apps/v1
kind: Deployment
metadata:
  name: causalnav
spec:
  replicas: 1
  template:
    spec:
      # Longer than CAUSALNAV_SHUTDOWN_GRACE_SECONDS: SIGTERM drains requests, hands running
      # jobs back to the queue and ends open streams before the kubelet's SIGKILL.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        fsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: causalnav
          image: causalnav:latest
          args: ["serve"]
          ports:
            - name: rest
              containerPort: 8080
            - name: grpc
              containerPort: 50051
          env:
            - name: CAUSALNAV_REST_ADDR
              value: "0.0.0.0:8080"
            - name: CAUSALNAV_GRPC_ADDR
              value: "0.0.0.0:50051"
            - name: CAUSALNAV_LOG_FORMAT
              value: json
            - name: CAUSALNAV_SHUTDOWN_GRACE_SECONDS
              value: "30"
            - name: CAUSALNAV_ADMIN_TOKENS
              valueFrom:
                secretKeyRef:
                  name: causalnav-tokens
                  key: admin
            - name: CAUSALNAV_ROBOT_TOKENS
              valueFrom:
                secretKeyRef:
                  name: causalnav-tokens
                  key: robot
          # Liveness: the process answers. Readiness: the store is reachable and the required
          # policies are loaded (docs/design.md §5.1), which is when robots may be routed here.
          livenessProbe:
            httpGet:
              path: /healthz
              port: rest
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz
              port: rest
            periodSeconds: 5
            failureThreshold: 2
          startupProbe:
            httpGet:
              path: /healthz
              port: rest
            periodSeconds: 2
            failureThreshold: 30
          # Sized from the benchmarks (README): queries against a 4096-state policy use well under
          # one core per 20k req/s; a plan job peaks at ~330 MiB (DR moment field, 200k
          # transitions) and at ~750 MiB for a 65536-state chain plan. No CPU limit, so job
          # bursts are not throttled.
          resources:
            requests:
              cpu: "1"
              memory: 768Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          # The root filesystem is read-only; SQLite's and the runtime's scratch files go here.
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
