# API + CPU worker + Redis (the shared queue). `docker compose -f docker/compose.yml up`
# Add the CUDA worker with `--profile gpu` on a machine with the NVIDIA container toolkit.
services:
  redis:
    image: redis:7-bookworm
    command: ["redis-server", "--save", "", "--appendonly", "no"]
  api:
    build: {context: .., dockerfile: docker/Dockerfile.cpu}
    command: [".venv/bin/owrt", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0",
              "--redis-url", "redis://redis:6379/0"]
    ports: ["127.0.0.1:8000:8000"]
    volumes: ["owrt-data:/data"]
    depends_on: [redis]
  worker:
    build: {context: .., dockerfile: docker/Dockerfile.cpu}
    command: [".venv/bin/owrt", "worker", "--device", "cpu", "--redis-url", "redis://redis:6379/0"]
    volumes: ["owrt-data:/data"]
    depends_on: [redis]
  cuda-worker:
    profiles: [gpu]
    build: {context: .., dockerfile: docker/Dockerfile.cuda-worker}
    command: [".venv/bin/owrt", "worker", "--device", "cuda", "--redis-url", "redis://redis:6379/0"]
    volumes: ["owrt-data:/data"]
    depends_on: [redis]
    deploy:
      resources:
        reservations:
          devices: [{driver: nvidia, count: 1, capabilities: [gpu]}]
volumes:
  owrt-data: {}
