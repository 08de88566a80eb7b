# docker compose up                      -> the app and its worker on SQLite in the named volume prefnav-data
# docker compose --profile postgres up   -> adds PostgreSQL; set PREFNAV_DATABASE_URL in .env
#                                           (see .env.example) to point the app at it
# Settings come from .env (compose reads it for the ${...} below); see .env.example.
services:
  app:
    build: .
    image: prefnav:latest
    environment:
      PREFNAV_DATA_DIR: /data
      PREFNAV_HOST: 0.0.0.0
      PREFNAV_PORT: "8000"
      # The viewer listens on the host's port inside the container too: the pages tell
      # browsers the viewer's own port, so the two must be the same number.
      PREFNAV_VISER_PORT: ${PREFNAV_VISER_PORT:-8080}
      PREFNAV_VISER_PUBLIC_URL: ${PREFNAV_VISER_PUBLIC_URL:-}
      PREFNAV_DATABASE_URL: ${PREFNAV_DATABASE_URL:-}
      PREFNAV_ADMIN_TOKEN: ${PREFNAV_ADMIN_TOKEN:-}
      PREFNAV_PUBLIC_URL: ${PREFNAV_PUBLIC_URL:-http://localhost:8000}
      # The worker is the service below (docs/operations.md, The worker).
      PREFNAV_RUN_WORKER: "false"
    ports:
      - "${PREFNAV_PORT:-8000}:8000"
      - "${PREFNAV_VISER_PORT:-8080}:${PREFNAV_VISER_PORT:-8080}"
    volumes:
      - prefnav-data:/data
    restart: unless-stopped

  # Renders the pairs and retrains the utility net: `prefnav worker`, on the app's database. It
  # waits for the app to migrate that database; restarted if it stops.
  worker:
    image: prefnav:latest
    command: [".venv/bin/prefnav", "worker"]
    environment:
      PREFNAV_DATA_DIR: /data
      PREFNAV_DATABASE_URL: ${PREFNAV_DATABASE_URL:-}
    volumes:
      - prefnav-data:/data
    depends_on:
      - app
    healthcheck:
      disable: true
    restart: unless-stopped

  postgres:
    image: postgres:16
    profiles: ["postgres"]
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-prefnav}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-prefnav}
      POSTGRES_DB: ${POSTGRES_DB:-prefnav}
    volumes:
      - prefnav-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U ${POSTGRES_USER:-prefnav}"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

volumes:
  prefnav-data:
  prefnav-pg:
