# bridgeseg on several processes: API replicas and worker replicas on one PostgreSQL and one
# S3-compatible bucket (MinIO here; any S3 works). From the repository root:
#   docker compose -f deploy/compose.yaml up --build --scale worker=2
# then http://127.0.0.1:8080/ (API key: change-me). Every process is the same image with a
# different --role; only PostgreSQL and the bucket hold state.
name: bridgeseg

x-bridgeseg: &bridgeseg
  build: {context: .., dockerfile: Dockerfile}
  image: bridgeseg:latest
  environment: &env
    BRIDGESEG_DATABASE: postgres://bridgeseg:bridgeseg@postgres:5432/bridgeseg
    BRIDGESEG_STORAGE: s3://bridgeseg/v1
    BRIDGESEG_API_KEYS: change-me
    AWS_ENDPOINT: http://minio:9000
    AWS_ALLOW_HTTP: "true"
    AWS_REGION: us-east-1
    AWS_ACCESS_KEY_ID: bridgeseg
    AWS_SECRET_ACCESS_KEY: bridgeseg-secret
  depends_on:
    postgres: {condition: service_healthy}
    bucket: {condition: service_completed_successfully}
  restart: unless-stopped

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
    <<: *bridgeseg
    command: ["serve", "--role", "api"]
    ports: ["8080:8080"]
    deploy:
      replicas: 2
      resources: {limits: {cpus: "1", memory: 512M}}
    # Two replicas behind one published port need a proxy in production; compose's own
    # round-robin over the service name serves the example.
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
      interval: 10s

  worker:
    <<: *bridgeseg
    command: ["serve", "--role", "worker"]
    environment:
      <<: *env
      BRIDGESEG_WORKERS: "1"
    deploy:
      replicas: 2
      # A job needs about 380 MB + 131 bytes per point (bench/results.md, 1M and 5M points):
      # 4 GiB holds a 25M-point scan. Each job uses every core it is given.
      resources: {limits: {cpus: "2", memory: 4G}}
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
      interval: 10s

volumes:
  pg: {}
  objects: {}
