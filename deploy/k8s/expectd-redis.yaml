# kubectl create secret generic expectd-tokens --from-file=tokens.txt   # see README, "Tokens"
# kubectl create secret generic expectd-redis --from-literal=EXPECTD_STATE=redis://:PASSWORD@expectd-redis:6379
#   (PASSWORD is redis.conf's `requirepass` below; rediss:// when Redis serves TLS)
# kubectl apply -f deploy/k8s/expectd-redis.yaml
#
# Three replicas sharing one Redis (README, "Replicas sharing Redis"): any pod serves any frame
# of any stream, so the Service needs no session affinity (with it, a frame costs one Redis
# round trip; without, about two). A frame is answered only once its state is in Redis, so a
# pod that dies loses no acknowledged frame. Readiness depends on Redis: a pod that cannot reach
# it leaves the Service (its frames would be 503 state_unavailable) and comes back by itself.
#
# What Redis itself may lose is its persistence setting's to decide (appendonly yes, below):
#   appendfsync always    every write fsynced before Redis answers: a crash of the Redis host
#                         loses nothing acknowledged, at the cost of a disk sync per frame.
#   appendfsync everysec  (here) fsynced once a second: a crash of the Redis process is safe
#                         (the kernel has the writes), a power cut of its host may lose the
#                         last second of acknowledged frames.
#   appendfsync no        the kernel decides (often ~30 s): the fastest, and a host crash may
#                         lose that much.
# A replica (Redis replication or Sentinel) bounds the loss by its lag instead; a lost stream
# state is never corrupt: the stream goes back to an older frame, and its next seq is stepped.
apiVersion: v1
kind: ConfigMap
metadata:
  name: expectd-redis
data:
  redis.conf: |
    appendonly yes
    appendfsync everysec
    dir /data
    save ""
    requirepass PASSWORD
    # What --max-streams means with shared state: Redis holds what fits, least recently used
    # streams evicted first (an idle lane stream takes about 4.5 KB).
    maxmemory 1gb
    maxmemory-policy allkeys-lru
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: expectd-redis
spec:
  serviceName: expectd-redis
  replicas: 1
  selector:
    matchLabels: { app: expectd-redis }
  template:
    metadata:
      labels: { app: expectd-redis }
    spec:
      containers:
        - name: redis
          image: redis:7
          args: ["/etc/redis/redis.conf"]
          ports:
            - { name: redis, containerPort: 6379 }
          readinessProbe:
            exec: { command: ["redis-cli", "ping"] }
            periodSeconds: 5
          resources:
            requests: { cpu: "1", memory: 1200Mi }
            limits: { memory: 1500Mi }
          volumeMounts:
            - { name: data, mountPath: /data }
            - { name: config, mountPath: /etc/redis }
      volumes:
        - name: config
          configMap: { name: expectd-redis }
  volumeClaimTemplates:
    - metadata: { name: data }
      spec:
        accessModes: [ReadWriteOnce]
        resources: { requests: { storage: 4Gi } }
---
apiVersion: v1
kind: Service
metadata:
  name: expectd-redis
spec:
  selector: { app: expectd-redis }
  ports:
    - { name: redis, port: 6379, targetPort: redis }
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: expectd-replicas
data:
  EXPECTD_ADDR: "0.0.0.0:8080"
  EXPECTD_ADMIN_ADDR: "0.0.0.0:9090"
  EXPECTD_AUTH_TOKENS: /etc/expectd/tokens.txt
  # The key expiry of each stream, refreshed by every frame.
  EXPECTD_IDLE_TTL: "3600"
  # Streams each replica caches between frames (a cache only saves a read).
  EXPECTD_MAX_STREAMS: "100000"
  EXPECTD_MAX_BODY: "1048576"
  EXPECTD_MAX_INFLIGHT: "1024"
  EXPECTD_SHUTDOWN_GRACE: "10"
  EXPECTD_LOG_FORMAT: json
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: expectd
  labels: { app: expectd }
spec:
  replicas: 3
  # No state in the pods: replace them one at a time.
  strategy:
    type: RollingUpdate
    rollingUpdate: { maxUnavailable: 1, maxSurge: 1 }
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
      terminationGracePeriodSeconds: 20
      containers:
        - name: expectd
          image: expectd:latest
          ports:
            - { name: http, containerPort: 8080 }
            - { name: admin, containerPort: 9090 }
          envFrom:
            - configMapRef: { name: expectd-replicas }
            - secretRef: { name: expectd-redis }
          livenessProbe:
            # Not Redis: a pod is alive while Redis is away, and recovers when it returns.
            httpGet: { path: /healthz, port: admin }
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            # Fails while Redis does not answer a PING (within 1 s).
            httpGet: { path: /readyz, port: admin }
            periodSeconds: 2
            failureThreshold: 2
          resources:
            requests: { cpu: "2", memory: 512Mi }
            limits: { memory: 1Gi }
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
          volumeMounts:
            - { name: tokens, mountPath: /etc/expectd, readOnly: true }
      volumes:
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
