# Redis + scalable fmgrasp workers sharing one artifact volume.
#
#   docker compose up -d --scale worker=4            # 4 worker containers, 1 process each
#   docker compose run --rm cli segments teddy       # submit a job and wait for it
#   docker compose run --rm cli status JOB_ID
#
# Every container sees the same FMGRASP_HOME (/data): the artifact cache, the job records
# and the Rerun recordings (copy them out with `docker compose cp`, or mount a host dir).
x-fmgrasp: &fmgrasp
  build: .
  image: fmgrasp:latest
  environment:
    FMGRASP_BROKER_URL: redis://redis:6379/0
    FMGRASP_RESULT_BACKEND: redis://redis:6379/1
    FMGRASP_HOME: /data
  volumes:
    - fmgrasp-data:/data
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
    deploy:
      replicas: 2

  cli:
    <<: *fmgrasp
    # Not started by `up`: use `docker compose run --rm cli <command>`.
    profiles: ["cli"]
    command: ["--help"]

volumes:
  fmgrasp-data:
