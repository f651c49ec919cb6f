#!/bin/sh
# One image, two roles: `api` (HTTP replicas) or `worker` (Celery); anything else is run as is.
# scripts/scaleout_local.py runs this same file for its local processes.
set -eu
role="${1:-api}"
[ $# -gt 0 ] && shift
case "$role" in
  api)
    echo api > "${TMPDIR:-/tmp}/fracture-role" 2>/dev/null || true
    exec fracture serve "$@"
    ;;
  worker)
    echo worker > "${TMPDIR:-/tmp}/fracture-role" 2>/dev/null || true
    # one task per pool process, acknowledged after it ends (see service/scaleout/celery_app.py)
    exec celery -A service.scaleout.worker:app worker \
      --loglevel "${FRACTURE_LOG_LEVEL:-info}" \
      --pool prefork --concurrency "${FRACTURE_WORKERS:-1}" --prefetch-multiplier 1 \
      --queues "${FRACTURE_QUEUE:-fracture}" --hostname "${FRACTURE_WORKER_NAME:-worker@%h}" \
      --without-gossip --without-mingle "$@"
    ;;
  *)
    exec "$role" "$@"
    ;;
esac
