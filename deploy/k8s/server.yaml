apiVersion: apps/v1
kind: Deployment
metadata:
  name: voxcast
  namespace: voxcast
spec:
  replicas: 2
  selector:
    matchLabels: {app: voxcast}
  template:
    metadata:
      labels: {app: voxcast}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001   # the image's voxcast user
        fsGroup: 10001
      containers:
        - name: server
          image: voxcast:latest  # docker build -f deploy/Dockerfile -t voxcast .
          args:
            - --tls-cert=/etc/voxcast/tls.crt
            - --tls-key=/etc/voxcast/tls.key
            - --auth-tokens=/etc/voxcast/tokens
            - --catalog=$(VOXCAST_CATALOG)
            - --pacs-allow=pacs.hospital.example:8042  # the PACS ingest may reach (none by default)
            - --metrics-listen=0.0.0.0:9464
            - --log=-
            - --cache-mb=8192
            - --jobs=1
          env:
            - name: VOXCAST_CATALOG
              valueFrom: {secretKeyRef: {name: voxcast, key: catalog}}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            tcpSocket: {port: grpc}
            periodSeconds: 5
          livenessProbe:
            exec:
              command: [sh, -c, 'VOXCAST_TOKEN=$(cat /etc/voxcast/probe-token) voxcast --server 127.0.0.1:50051 --tls-ca /etc/voxcast/tls.crt health']
            periodSeconds: 20
            timeoutSeconds: 5
          resources:
            requests: {cpu: "2", memory: 12Gi}
            limits: {memory: 16Gi}
          volumeMounts:
            - {name: store, mountPath: /var/lib/voxcast}
            - {name: secret, mountPath: /etc/voxcast, readOnly: true}
      terminationGracePeriodSeconds: 20
      volumes:
        - name: store
          persistentVolumeClaim: {claimName: voxcast-store}
        - name: secret
          secret:
            secretName: voxcast
            defaultMode: 0400
---
# Headless: DNS returns every ready pod, and clients balance over them (round_robin).
apiVersion: v1
kind: Service
metadata:
  name: voxcast
  namespace: voxcast
spec:
  clusterIP: None
  selector: {app: voxcast}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
---
apiVersion: v1
kind: Service
metadata:
  name: voxcast-metrics
  namespace: voxcast
  # /metrics answers a `metrics` token from the tokens file, as the password of HTTP basic
  # auth: scrape with basic_auth {username: prometheus, password_file: ...}.
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9464"
spec:
  selector: {app: voxcast}
  ports:
    - {name: metrics, port: 9464, targetPort: metrics}
