# kubectl create secret generic expectd-tokens --from-file=tokens.txt   # see README, "Tokens"
# kubectl apply -f deploy/k8s/expectd.yaml
# One replica: stream state lives in the process (and its snapshot on the volume), so a stream
# must always reach the same pod; to scale out, see expectd-redis.yaml (replicas sharing Redis).
# The data port needs a token (the server refuses a non-loopback address without a token file);
# probes and the scraper use the admin port, which needs none and answers however busy the data
# port is. Keep the admin port off the Service: only the kubelet and Prometheus reach it.
apiVersion: v1
kind: ConfigMap
metadata:
  name: expectd
data:
  EXPECTD_ADDR: "0.0.0.0:8080"
  EXPECTD_ADMIN_ADDR: "0.0.0.0:9090"
  EXPECTD_AUTH_TOKENS: /etc/expectd/tokens.txt
  EXPECTD_SNAPSHOT: /var/lib/expectd/state.snap
  EXPECTD_SNAPSHOT_EVERY: "60"
  EXPECTD_MAX_STREAMS: "100000"
  EXPECTD_IDLE_TTL: "3600"
  EXPECTD_MAX_BODY: "1048576"
  EXPECTD_MAX_INFLIGHT: "1024"
  EXPECTD_SHUTDOWN_GRACE: "10"
  EXPECTD_LOG_FORMAT: json
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: expectd-state
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 2Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: expectd
  labels: { app: expectd }
spec:
  replicas: 1
  strategy: { type: Recreate }
  selector:
    matchLabels: { app: expectd }
  template:
    metadata:
      labels: { app: expectd }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      # Longer than EXPECTD_SHUTDOWN_GRACE plus the time to write the snapshot.
      terminationGracePeriodSeconds: 30
      containers:
        - name: expectd
          image: expectd:latest
          ports:
            - { name: http, containerPort: 8080 }
            - { name: admin, containerPort: 9090 }
          envFrom:
            - configMapRef: { name: expectd }
          livenessProbe:
            httpGet: { path: /healthz, port: admin }
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: { path: /readyz, port: admin }
            periodSeconds: 5
            failureThreshold: 2
          resources:
            requests: { cpu: "2", memory: 1Gi }
            limits: { memory: 2Gi }
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
          volumeMounts:
            - { name: state, mountPath: /var/lib/expectd }
            # SIGHUP (or a new pod) reads the token file again.
            - { name: tokens, mountPath: /etc/expectd, readOnly: true }
      volumes:
        - name: state
          persistentVolumeClaim: { claimName: expectd-state }
        - name: tokens
          secret: { secretName: expectd-tokens, defaultMode: 0400 }
---
apiVersion: v1
kind: Service
metadata:
  name: expectd
  labels: { app: expectd }
spec:
  selector: { app: expectd }
  ports:
    - { name: http, port: 80, targetPort: http }
