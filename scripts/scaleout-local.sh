#!/bin/sh
# Scale-out locally, without Docker: see scripts/scaleout_local.py --help.
cd "$(dirname "$0")/.." || exit 1
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
exec "$PY" scripts/scaleout_local.py "$@"
