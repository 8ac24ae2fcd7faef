# docker compose -f docker/compose.yaml up        (CPU)
# docker compose -f docker/compose.yaml --profile gpu up perch-jax-cuda   (NVIDIA GPU)
services:
  perch-jax:
    build: {context: .., dockerfile: docker/Dockerfile}
    ports: ["8000:8000"]
    volumes: ["perch-data:/data"]
    environment:
      PERCH_JAX_MAX_TIME_LIMIT: "600"
      # PERCH_JAX_API_KEY: "change-me"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]
      interval: 30s
      timeout: 5s
      start_period: 60s
    restart: unless-stopped
  perch-jax-cuda:
    profiles: ["gpu"]
    build: {context: .., dockerfile: docker/Dockerfile.cuda}
    ports: ["8000:8000"]
    volumes: ["perch-data:/data"]
    # environment:
    #   PERCH_JAX_MAX_RUNNING: "4"   # searches at once, their scoring coalesced on the GPU (not measured: BENCHMARKS.md)
    deploy:
      resources:
        reservations:
          devices: [{driver: nvidia, count: 1, capabilities: [gpu]}]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]
      interval: 30s
      timeout: 5s
      start_period: 120s
    restart: unless-stopped
volumes:
  perch-data: {}
