# The whole app: study server (API + worker), the shipped policy, embedded SQLite by default.
# Installed exactly as the README installs it (scripts/setup.sh), so the two cannot drift.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    # Outside our dev machines torch==2.13.0 must come from the CPU wheel index.
    TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu \
    PREFNAV_DATA_DIR=/data \
    PREFNAV_HOST=0.0.0.0 \
    PREFNAV_PORT=8000 \
    PREFNAV_VISER_PORT=8080

RUN useradd --create-home --uid 10001 prefnav && mkdir -p /data /app && chown prefnav:prefnav /data /app
WORKDIR /app
COPY --chown=prefnav:prefnav . /app
USER prefnav
RUN bash scripts/setup.sh --extras=postgres

VOLUME ["/data"]
EXPOSE 8000 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD .venv/bin/python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status != 200)"
# The same command the README runs (migrations run at start).
CMD [".venv/bin/prefnav", "serve", "--demo"]
