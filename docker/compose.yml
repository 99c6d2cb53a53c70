# API + CPU worker + Redis (the shared queue). `docker compose -f docker/compose.yml up`
# Put one API key per line in docker/api-keys (not committed); clients send it as a bearer token.
# Add the CUDA worker with `--profile gpu` on a machine with the NVIDIA container toolkit.
services:
  redis:
    image: redis:7-bookworm
    # every job record is written through to the append-only file: a restart forgets nothing
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes: ["redis-data:/data"]
    healthcheck: {test: ["CMD", "redis-cli", "ping"], interval: 10s, timeout: 3s}
  api:
    build: {context: .., dockerfile: docker/Dockerfile.cpu}
    command: ["owrt", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0",
              "--redis-url", "redis://redis:6379/0", "--source-dir", "/sources"]
    environment: {OWRT_SERVICE_API_KEYS_FILE: /run/secrets/api-keys}
    secrets: [api-keys]
    ports: ["127.0.0.1:8000:8000"]
    volumes: ["owrt-data:/data", "./sources:/sources:ro"]
    depends_on: {redis: {condition: service_healthy}}
  worker:
    build: {context: .., dockerfile: docker/Dockerfile.cpu}
    command: ["owrt", "worker", "--device", "cpu", "--redis-url", "redis://redis:6379/0", "--source-dir", "/sources"]
    volumes: ["owrt-data:/data", "./sources:/sources:ro"]
    depends_on: {redis: {condition: service_healthy}}
  cuda-worker:
    profiles: [gpu]
    build: {context: .., dockerfile: docker/Dockerfile.cuda-worker}
    command: ["owrt", "worker", "--device", "cuda", "--redis-url", "redis://redis:6379/0", "--source-dir", "/sources"]
    volumes: ["owrt-data:/data", "./sources:/sources:ro"]
    depends_on: {redis: {condition: service_healthy}}
    deploy:
      resources:
        reservations:
          devices: [{driver: nvidia, count: 1, capabilities: [gpu, graphics, compute, utility]}]
secrets:
  api-keys: {file: ./api-keys}
volumes:
  owrt-data: {}
  redis-data: {}
