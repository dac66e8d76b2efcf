# acpstudy on many workers: one PostgreSQL database, an init job that creates the study (and
# builds its expert), N workers, and optuna-dashboard on 127.0.0.1 only.
#
#   cp docker/.env.example docker/.env        # then set a real password in docker/.env
#   docker compose -f docker/compose.yaml --env-file docker/.env up -d --build --scale worker=4
#
# Every credential comes from the env file (variable substitution); nothing is hard-coded. The
# worker and dashboard `command:` lists are what tests/test_deploy.py runs against a real
# PostgreSQL server; keep them plain lists. The file is written for the Compose specification
# and also validates with Debian's docker-compose 1.29 (`docker-compose ... config -q`), which
# honours deploy.replicas and service_completed_successfully too. The storage URL embeds the
# password: keep it to letters and digits (see docker/.env.example).

x-storage: &storage "postgresql://${POSTGRES_USER:?set POSTGRES_USER in docker/.env}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}@postgres:5432/${POSTGRES_DB:?set POSTGRES_DB in docker/.env}"

x-acpstudy: &acpstudy
  image: ${ACPSTUDY_IMAGE:-acpstudy:latest}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true  # tini as PID 1: signals reach acpstudy, zombies are reaped
  volumes:
    - artifacts:/artifacts
    - cache:/cache

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: ${POSTGRES_USER:?set POSTGRES_USER in docker/.env}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in docker/.env}
      POSTGRES_DB: ${POSTGRES_DB:?set POSTGRES_DB in docker/.env}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U \"$${POSTGRES_USER}\" -d \"$${POSTGRES_DB}\""]
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 10s
    restart: unless-stopped
    # not published: only the other services reach it, on the compose network

  # Creates the study once (or resumes it: same task and method), trains or loads the expert and
  # stores it in the artifact volume. The study itself is defined in docker/study.yaml.
  init:
    <<: *acpstudy
    command:
      - study
      - create
      - --study
      - ${ACPSTUDY_STUDY:-acpstudy}
      - --config
      - /config/study.yaml
      - --storage
      - *storage
      - --artifacts
      - /artifacts
    volumes:
      - artifacts:/artifacts
      - cache:/cache
      - ./study.yaml:/config/study.yaml:ro
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  worker:
    <<: *acpstudy
    command:
      - worker
      - --study
      - ${ACPSTUDY_STUDY:-acpstudy}
      - --storage
      - *storage
      - --n-trials
      - ${ACPSTUDY_N_TRIALS:-100}
      - --artifacts
      - /artifacts
    deploy:
      replicas: ${ACPSTUDY_WORKERS:-2}
    depends_on:
      postgres:
        condition: service_healthy
      init:
        condition: service_completed_successfully
    # exit 0 once the study holds N finished trials; a crash restarts the worker (a stopped
    # worker's trial was marked FAIL and re-enqueued, and the next worker retries it)
    restart: on-failure
    stop_grace_period: 30s

  dashboard:
    <<: *acpstudy
    command:
      - dashboard
      - --storage
      - *storage
      - --host
      - 0.0.0.0
      - --port
      - "8080"
      - --artifacts
      - /artifacts
    ports:
      # optuna-dashboard has no authentication: published on the loopback interface only
      # (reach it from elsewhere through an SSH tunnel: ssh -L 8080:127.0.0.1:8080 host)
      - "127.0.0.1:${ACPSTUDY_DASHBOARD_PORT:-8080}:8080"
    depends_on:
      postgres:
        condition: service_healthy
      init:
        condition: service_completed_successfully
    restart: unless-stopped

volumes:
  pgdata:
  artifacts:
  cache:
