#!/usr/bin/env bash
# Run the test suite: everything on SQLite, then the server suite again on PostgreSQL
# (started on loopback by scripts/start_postgres.sh). Fails when a test fails or none ran.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
.venv/bin/python -m pytest "$@"
if pg_url=$(bash scripts/start_postgres.sh); then
  echo "--- server suite on PostgreSQL ($pg_url)"
  PREFNAV_TEST_POSTGRES_URL="$pg_url" .venv/bin/python -m pytest tests/server "$@"
elif [ "${CI:-}" = "true" ]; then
  echo "PostgreSQL could not be started; CI runs the server suite on it" >&2
  exit 1
else
  echo "PostgreSQL not available: skipped the server suite's PostgreSQL run" >&2
fi
