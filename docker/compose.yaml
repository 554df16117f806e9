# The scale-out deployment: API replicas and worker hosts share the blob volume,
# Huey's queue lives in Redis and the job store in PostgreSQL.
# Set SALIENCE_API_KEYS before exposing the API beyond this host.
name: salience

x-salience-env: &salience-env
  SALIENCE_DATA_DIR: /data
  SALIENCE_REDIS_URL: redis://redis:6379/0
  SALIENCE_DATABASE_URL: postgresql://salience:salience@postgres:5432/salience
  SALIENCE_API_KEYS: ${SALIENCE_API_KEYS:-}

services:
  api:
    build: { context: .., dockerfile: docker/Dockerfile }
    image: salience:latest
    command: ["serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    environment: *salience-env
    ports: ["127.0.0.1:8000:8000"]
    volumes: ["blobs:/data"]
    depends_on:
      redis: { condition: service_healthy }
      postgres: { condition: service_healthy }

  worker:
    image: salience:latest
    command: ["worker", "--workers", "2"]
    environment: *salience-env
    volumes: ["blobs:/data"]
    deploy: { replicas: 2 }
    depends_on:
      api: { condition: service_started }
      redis: { condition: service_healthy }
      postgres: { condition: service_healthy }

  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]
    volumes: ["redis:/data"]
    healthcheck: { test: ["CMD", "redis-cli", "ping"], interval: 5s, retries: 10 }

  postgres:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: salience
      POSTGRES_PASSWORD: salience
      POSTGRES_DB: salience
    volumes: ["postgres:/var/lib/postgresql/data"]
    healthcheck: { test: ["CMD", "pg_isready", "-U", "salience"], interval: 5s, retries: 10 }

volumes:
  blobs:
  redis:
  postgres:
