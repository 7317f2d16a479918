# bridgeseg on several processes: API replicas and worker replicas on one PostgreSQL and one
# S3-compatible bucket (MinIO here; any S3 works). From the repository root:
#   docker compose -f deploy/compose.yaml up --build
# then http://127.0.0.1:8080/ (API key: change-me); `--scale worker=N` for more workers. Every process is the same image with a
# different --role; only PostgreSQL and the bucket hold state.
name: bridgeseg

# The settings every bridgeseg process shares (YAML aliases below).
x-env: &env
  BRIDGESEG_DATABASE: postgres://bridgeseg:bridgeseg@postgres:5432/bridgeseg
  BRIDGESEG_STORAGE: s3://bridgeseg/v1
  BRIDGESEG_API_KEYS: change-me
  AWS_ENDPOINT: http://minio:9000
  AWS_ALLOW_HTTP: "true"
  AWS_REGION: us-east-1
  AWS_ACCESS_KEY_ID: bridgeseg
  AWS_SECRET_ACCESS_KEY: bridgeseg-secret
x-depends: &depends
  postgres: {condition: service_healthy}
  bucket: {condition: service_completed_successfully}

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: bridgeseg
      POSTGRES_PASSWORD: bridgeseg
      POSTGRES_DB: bridgeseg
    volumes: [pg:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "bridgeseg"]
      interval: 2s
      retries: 30

  minio:
    image: minio/minio:latest
    command: server /data
    environment:
      MINIO_ROOT_USER: bridgeseg
      MINIO_ROOT_PASSWORD: bridgeseg-secret
    volumes: [objects:/data]

  # Creates the bucket once. (MinIO removes the parts of abandoned multipart uploads, an
  # upload cut by a crash, after 24 h by itself; on AWS add a lifecycle rule
  # AbortIncompleteMultipartUpload.)
  bucket:
    image: minio/mc:latest
    depends_on: [minio]
    entrypoint: >-
      sh -c "until mc alias set s3 http://minio:9000 bridgeseg bridgeseg-secret; do sleep 1; done;
             mc mb --ignore-existing s3/bridgeseg"

  api:
    build: {context: .., dockerfile: Dockerfile}
    image: bridgeseg:latest
    command: ["serve", "--role", "api"]
    environment: *env
    depends_on: *depends
    restart: unless-stopped
    # One replica on the published port; more API replicas go behind a load balancer (the
    # Kubernetes manifests run two behind a Service).
    ports: ["8080:8080"]
    deploy:
      replicas: 1
      resources: {limits: {cpus: "1", memory: 512M}}
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
      interval: 10s

  worker:
    image: bridgeseg:latest
    command: ["serve", "--role", "worker"]
    environment: *env
    depends_on: *depends
    restart: unless-stopped
    deploy:
      replicas: 2
      # A job needs about 380 MB + 131 bytes per point (docs/scaling.md): 4 GiB holds a
      # 25M-point scan. Each job uses every core it is given; one job per worker (the default).
      resources: {limits: {cpus: "2", memory: 4G}}
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
      interval: 10s

volumes:
  pg: {}
  objects: {}
