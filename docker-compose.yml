# Redis + scalable fmgrasp workers sharing one state directory.
#
#   mkdir -p data && sudo chown 1000 data              # the containers run as uid 1000
#   docker compose up -d --scale worker=4              # 4 worker containers, 1 process each
#   docker compose run --rm cli run teddy -d 2 --trials 1
#   docker compose run --rm cli table1 --out /data/table1
#   docker compose run --rm cli status JOB_ID
#
# Every container sees the same FMGRASP_HOME, the bind-mounted ./data (the artifact cache,
# the job records, the Rerun recordings and any --out under /data), so results stay on the
# host: `fmgrasp view JOB` with FMGRASP_HOME=./data opens them there.
x-fmgrasp: &fmgrasp
  build: .
  image: fmgrasp:latest
  environment:
    FMGRASP_BROKER_URL: redis://redis:6379/0
    FMGRASP_RESULT_BACKEND: redis://redis:6379/1
    FMGRASP_HOME: /data
  volumes:
    - ./data:/data
  depends_on:
    redis:
      condition: service_healthy

services:
  redis:
    image: redis:7-bookworm
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      timeout: 2s
      retries: 15

  worker:
    <<: *fmgrasp
    # One process per container; scale with `--scale worker=N` (one per core).
    command: ["worker", "--concurrency", "1", "--loglevel", "INFO"]
    restart: unless-stopped
    healthcheck:
      # the worker answers its own name on the broker (celery's control ping)
      test: ["CMD-SHELL", "celery -A workers.app inspect ping -d fmgrasp@$$HOSTNAME -t 5 > /dev/null"]
      interval: 30s
      timeout: 15s
      start_period: 60s
      retries: 3
    deploy:
      replicas: 2

  cli:
    <<: *fmgrasp
    # Not started by `up`: use `docker compose run --rm cli <command>`.
    profiles: ["cli"]
    command: ["--help"]
