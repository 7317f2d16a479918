# bridgeseg on Kubernetes: an API Deployment and a worker Deployment of the same image with
# different --role, on an external PostgreSQL and S3 bucket (Secret bridgeseg-backends:
# database-url, api-keys, aws-access-key-id, aws-secret-access-key; ConfigMap
# bridgeseg-config: storage, aws-region, aws-endpoint for a non-AWS store).
#   kubectl apply -f deploy/kubernetes/bridgeseg.yaml
# Probes: /healthz (the process answers) for liveness, /readyz (database and bucket answer,
# and on a worker its worker loop runs) for readiness. Resources from the measured memory:
# a job needs about 380 MB + 131 bytes per point (bench/results.md at 1M and 5M points), so a
# 4 GiB worker holds scans up to ~25M points; its task processes get 3/4 of the container's
# limit (job_memory_limit_bytes reads the cgroup), and larger jobs are refused before queueing.
apiVersion: v1
kind: ConfigMap
metadata: {name: bridgeseg-config}
data:
  storage: s3://my-bridge-scans/bridgeseg
  aws-region: eu-west-1
---
apiVersion: apps/v1
kind: Deployment
metadata: {name: bridgeseg-api, labels: {app: bridgeseg, role: api}}
spec:
  replicas: 2
  selector: {matchLabels: {app: bridgeseg, role: api}}
  template:
    metadata: {labels: {app: bridgeseg, role: api}}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: api
          image: bridgeseg:latest
          args: ["serve", "--role", "api"]
          ports: [{name: http, containerPort: 8080}]
          env:
            - {name: BRIDGESEG_DATABASE, valueFrom: {secretKeyRef: {name: bridgeseg-backends, key: database-url}}}
            - {name: BRIDGESEG_API_KEYS, valueFrom: {secretKeyRef: {name: bridgeseg-backends, key: api-keys}}}
            - {name: BRIDGESEG_STORAGE, valueFrom: {configMapKeyRef: {name: bridgeseg-config, key: storage}}}
            - {name: AWS_REGION, valueFrom: {configMapKeyRef: {name: bridgeseg-config, key: aws-region}}}
            - {name: AWS_ACCESS_KEY_ID, valueFrom: {secretKeyRef: {name: bridgeseg-backends, key: aws-access-key-id}}}
            - {name: AWS_SECRET_ACCESS_KEY, valueFrom: {secretKeyRef: {name: bridgeseg-backends, key: aws-secret-access-key}}}
            - {name: BRIDGESEG_LOG_FORMAT, value: json}
          # Uploads stream through to the bucket: the API holds no scan, only a few MiB of
          # buffers per upload (multipart parts of 16 MiB).
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {cpu: "1", memory: 1Gi}
          livenessProbe: {httpGet: {path: /healthz, port: http}, periodSeconds: 10}
          readinessProbe: {httpGet: {path: /readyz, port: http}, periodSeconds: 5}
          volumeMounts: [{name: scratch, mountPath: /data}]
      volumes: [{name: scratch, emptyDir: {}}]
---
apiVersion: v1
kind: Service
metadata: {name: bridgeseg}
spec:
  selector: {app: bridgeseg, role: api}
  ports: [{name: http, port: 80, targetPort: http}]
---
apiVersion: apps/v1
kind: Deployment
metadata: {name: bridgeseg-worker, labels: {app: bridgeseg, role: worker}}
spec:
  replicas: 3
  selector: {matchLabels: {app: bridgeseg, role: worker}}
  template:
    metadata: {labels: {app: bridgeseg, role: worker}}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      # A running job's lease expires 10 s after its worker stops renewing it; SIGTERM gives
      # it the grace period to finish first, then re-queues it.
      terminationGracePeriodSeconds: 40
      containers:
        - name: worker
          image: bridgeseg:latest
          args: ["serve", "--role", "worker"]
          ports: [{name: http, containerPort: 8080}]
          env:
            - {name: BRIDGESEG_DATABASE, valueFrom: {secretKeyRef: {name: bridgeseg-backends, key: database-url}}}
            - {name: BRIDGESEG_STORAGE, valueFrom: {configMapKeyRef: {name: bridgeseg-config, key: storage}}}
            - {name: AWS_REGION, valueFrom: {configMapKeyRef: {name: bridgeseg-config, key: aws-region}}}
            - {name: AWS_ACCESS_KEY_ID, valueFrom: {secretKeyRef: {name: bridgeseg-backends, key: aws-access-key-id}}}
            - {name: AWS_SECRET_ACCESS_KEY, valueFrom: {secretKeyRef: {name: bridgeseg-backends, key: aws-secret-access-key}}}
            - {name: BRIDGESEG_WORKERS, value: "1"}
            - {name: BRIDGESEG_SHUTDOWN_GRACE_SECS, value: "30"}
            - {name: BRIDGESEG_LOG_FORMAT, value: json}
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "2", memory: 4Gi}
          livenessProbe: {httpGet: {path: /healthz, port: http}, periodSeconds: 10}
          readinessProbe: {httpGet: {path: /readyz, port: http}, periodSeconds: 5}
          # Scratch: the fetched scan and the task's outputs before upload (about 3x the
          # scan's file size).
          volumeMounts: [{name: scratch, mountPath: /data}]
      volumes: [{name: scratch, emptyDir: {sizeLimit: 20Gi}}]
