# The lab server with PostgreSQL for its sessions: `docker compose up -d`, then
# `docker compose logs server` shows the start-up URLs with the tokens.
# Fixed tokens: export ARMLAB_OPERATOR_TOKEN / ARMLAB_VIEWER_TOKEN (>= 8 characters)
# before `docker compose up` (they pass through; unset, the server generates them).
# Valid for Compose v2 (`docker compose`) and v1 (`docker-compose`). See docs/sessions.md.

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: armlab
      POSTGRES_PASSWORD: ${ARMLAB_DB_PASSWORD:-armlab}
      POSTGRES_DB: armlab
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U armlab -d armlab"]
      interval: 2s
      timeout: 3s
      retries: 30
    restart: unless-stopped

  server:
    build: .
    image: armlab-server:latest
    depends_on:
      db:
        condition: service_healthy
    environment:
      ARMLAB_DATABASE_URL: postgresql+psycopg://armlab:${ARMLAB_DB_PASSWORD:-armlab}@db:5432/armlab
      ARMLAB_DATA_DIR: /data
      ARMLAB_OPERATOR_TOKEN:   # empty: passed through from the shell, left unset if it is unset
      ARMLAB_VIEWER_TOKEN:
    ports:
      - "127.0.0.1:8000:8000"   # loopback only, as `armlab serve` by default
    volumes:
      - armlab-data:/data
    # the control loop asks for SCHED_FIFO; without these it runs best-effort
    # and /api/status says so
    cap_add:
      - SYS_NICE
    ulimits:
      rtprio: 99
    restart: unless-stopped

volumes:
  pgdata:
  armlab-data:
