apiVersion: apps/v1
kind: Deployment
metadata:
  name: causalnav
spec:
  template:
    spec:
      containers:
        - name: causalnav
          env:
            - name: CAUSALNAV_TLS_CERT
              value: /etc/causalnav/tls/tls.crt
            - name: CAUSALNAV_TLS_KEY
              value: /etc/causalnav/tls/tls.key
            # - name: CAUSALNAV_TLS_CLIENT_CA
            #   value: /etc/causalnav/tls/tls.client-ca
          livenessProbe:
            httpGet:
              scheme: HTTPS
          readinessProbe:
            httpGet:
              scheme: HTTPS
          startupProbe:
            httpGet:
              scheme: HTTPS
          volumeMounts:
            - name: tls
              mountPath: /etc/causalnav/tls
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: causalnav-tls
            defaultMode: 0440
