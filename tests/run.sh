#!/usr/bin/env bash
# Set up a fresh virtual environment, install hexdob-gcs with its test extra, lint,
# type-check and run the whole test suite. This is the README's test command and what
# .ci/run calls.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${HEXDOB_VENV:-.venv}"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip >/dev/null
"$VENV/bin/python" -m pip install --quiet -e ".[test]"
echo "== ruff"
"$VENV/bin/ruff" check hexdob_gcs sitl tests
echo "== mypy"
"$VENV/bin/mypy"
echo "== pytest"
# three workers on two cores, a test file each at a time (a file's tests share its SITL):
# most flights are a SITL and the app taking turns (one core between them) or a real-time
# flight waiting on the clock. The files that run ArduPilot's or PX4's own SITL are one
# group (tests/conftest.py): they run one after another on one worker, beside the bundled
# SITL's flights on the other two. HEXDOB_TEST_WORKERS=0 runs everything in this process.
"$VENV/bin/python" -m pytest -n "${HEXDOB_TEST_WORKERS:-3}" --dist loadgroup "$@"
