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
"$VENV/bin/python" -m pytest "$@"
