# meshbake, distributed: the API, bake workers, Redis (the Dramatiq queue) and PostgreSQL (the job store).
#
#   cd docker && cp env.example .env && $EDITOR .env      # POSTGRES_PASSWORD at least
#   docker compose up -d --build --scale worker=3          # one worker container per machine's worth of cores
#   docker compose --profile minio up -d --build           # S3 storage on MinIO instead of the shared volume
#   docker compose --profile embedded up embedded          # the API with its own workers alone (SQLite, no Redis)
#
# Uploads and results go to MESHBAKE_STORAGE: by default the `shared` volume that the API and every worker mount
# (on one host, or a shared filesystem across hosts); s3://bucket/prefix puts them in S3 or MinIO. See README.md,
# "Deploying". tests/docker checks this file against the Compose Specification's schema, and tests/distributed
# runs these services' commands as local processes.
name: meshbake

x-meshbake: &meshbake
  image: ${MESHBAKE_IMAGE:-meshbake:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  restart: unless-stopped
  environment: &meshbake-environment
    MESHBAKE_DATABASE_URL: postgresql://meshbake:${POSTGRES_PASSWORD:-}@postgres:5432/meshbake
    MESHBAKE_QUEUE: redis://redis:6379/0
    MESHBAKE_STORAGE: ${MESHBAKE_STORAGE:-/srv/meshbake/shared}
    MESHBAKE_S3_ENDPOINT_URL: ${MESHBAKE_S3_ENDPOINT_URL:-}
    AWS_ACCESS_KEY_ID: ${AWS_ACCESS_KEY_ID:-}
    AWS_SECRET_ACCESS_KEY: ${AWS_SECRET_ACCESS_KEY:-}
    AWS_DEFAULT_REGION: ${AWS_DEFAULT_REGION:-us-east-1}
    MESHBAKE_API_KEYS: ${MESHBAKE_API_KEYS:-}
    MESHBAKE_WEBHOOK_SECRET: ${MESHBAKE_WEBHOOK_SECRET:-}
  volumes:
    - shared:/srv/meshbake/shared
  depends_on: &meshbake-depends
    postgres:
      condition: service_healthy
    redis:
      condition: service_healthy
    minio-bucket:
      condition: service_completed_successfully
      required: false  # only with the minio profile

services:
  api:
    <<: *meshbake
    command: ["meshbake", "serve", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "${MESHBAKE_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "python", "-m", "api.healthcheck", "api"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s

  worker:
    # No name, port or host path of its own, so `--scale worker=N` runs N of them.
    <<: *meshbake
    command: ["meshbake", "worker"]
    stop_grace_period: 40s  # a bake in hand is stopped and handed back to the queue
    healthcheck:
      test: ["CMD", "python", "-m", "api.healthcheck", "worker"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 300s  # the first start on a new CPU compiles the kernels

  redis:
    image: redis:7.4-bookworm
    # Append-only file: a restart keeps the queued messages; whatever it loses, the reconciler sends again.
    command: ["redis-server", "--appendonly", "yes"]
    restart: unless-stopped
    volumes:
      - redis:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  postgres:
    image: postgres:17-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: meshbake
      POSTGRES_DB: meshbake
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-}  # required: the server refuses to start without one
    volumes:
      - postgres:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U meshbake -d meshbake"]
      interval: 5s
      timeout: 3s
      retries: 10

  minio:
    profiles: ["minio"]
    image: minio/minio:RELEASE.2024-11-07T00-52-20Z
    command: ["server", "/data", "--console-address", ":9001"]
    restart: unless-stopped
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-meshbake}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-}  # at least 8 characters
    ports:
      - "${MINIO_CONSOLE_PORT:-9001}:9001"
    volumes:
      - minio:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 3s
      retries: 10

  minio-bucket:
    # A one-shot job: creates the bucket that MESHBAKE_STORAGE=s3://meshbake/ names, then exits.
    profiles: ["minio"]
    image: minio/minio:RELEASE.2024-11-07T00-52-20Z
    depends_on:
      minio:
        condition: service_healthy
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:-meshbake}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:-}
    entrypoint: ["/bin/sh", "-c"]
    command:
      - mc alias set local http://minio:9000 "$$MINIO_ROOT_USER" "$$MINIO_ROOT_PASSWORD" && mc mb --ignore-existing local/meshbake
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 3s
      retries: 3
    restart: "no"

  embedded:
    # Embedded mode: the API with its own worker processes, SQLite and files in one volume; no Redis, no PostgreSQL.
    profiles: ["embedded"]
    image: ${MESHBAKE_IMAGE:-meshbake:latest}
    build:
      context: ..
      dockerfile: docker/Dockerfile
    init: true
    restart: unless-stopped
    command: ["meshbake", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "1"]
    environment:
      MESHBAKE_API_KEYS: ${MESHBAKE_API_KEYS:-}
      MESHBAKE_WEBHOOK_SECRET: ${MESHBAKE_WEBHOOK_SECRET:-}
    ports:
      - "${MESHBAKE_PORT:-8000}:8000"
    volumes:
      - embedded:/var/lib/meshbake
    healthcheck:
      test: ["CMD", "python", "-m", "api.healthcheck", "api"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s

volumes:
  shared:
  redis:
  postgres:
  minio:
  embedded:
