# Several workers on one database: `docker compose up --scale worker=4`. The API (and UI) on 127.0.0.1:8000.
# On several machines without Docker: README, "Several machines".
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: dualarm
      POSTGRES_PASSWORD: dualarm
      POSTGRES_DB: dualarm
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U dualarm -d dualarm"]
      interval: 5s
      timeout: 5s
      retries: 12

  api:
    build: .
    depends_on:
      postgres:
        condition: service_healthy
    environment: &dualarm-env
      DUALARM_DATABASE_URL: postgresql+psycopg://dualarm:dualarm@postgres:5432/dualarm
      DUALARM_DATA_DIR: /data
      DUALARM_ARTIFACTS_DIR: /artifacts
      DUALARM_HOST: 0.0.0.0
      DUALARM_WORKERS: "0"          # the worker service consumes the queue
      DUALARM_VISER_PORT: "8080"
    volumes:
      - artifacts:/artifacts
    ports:
      - "127.0.0.1:8000:8000"
      - "127.0.0.1:8080:8080"
    command: ["dualarm", "serve"]   # applies the migrations, then serves

  worker:
    build: .
    depends_on:
      postgres:
        condition: service_healthy
    environment: *dualarm-env
    volumes:
      - artifacts:/artifacts        # every worker and the API see the same checkpoints, models and recordings
    command: ["dualarm", "worker"]
    stop_signal: SIGTERM            # a warm stop: the job checkpoints and goes back to the queue
    stop_grace_period: 120s

volumes:
  postgres-data:
  artifacts:
