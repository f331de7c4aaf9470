#!/usr/bin/env bash
# The main job on the embedded defaults: start the service (SQLite, local artifact store,
# in-process worker, shipped default library), do a real /select, print z*, the metric the
# library recommends and both views of the pick (EPIC loss, imagined return).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
PORT=${SKILLMATCH_DEMO_PORT:-8765}
export SKILLMATCH_DATA_DIR=${SKILLMATCH_DATA_DIR:-./.skillmatch}
$BIN/skillmatch migrate
$BIN/skillmatch serve --host 127.0.0.1 --port "$PORT" > .skillmatch-demo.log 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 1 120); do
  curl -fsS "http://127.0.0.1:$PORT/readyz" >/dev/null 2>&1 && break
  kill -0 $server 2>/dev/null || { cat .skillmatch-demo.log; exit 1; }
  sleep 0.5
done
echo "service up on http://127.0.0.1:$PORT (log: .skillmatch-demo.log)"
body='{"library": "planar-default:stable", "method": "cem",
       "task": {"goal": {"feature": "pos", "target": [100, -100]}}}'
echo "POST /select $body"
curl -fsS -X POST "http://127.0.0.1:$PORT/select" -H 'content-type: application/json' -d "$body" \
  | $BIN/python -c 'import json,sys; r=json.load(sys.stdin); print(json.dumps({k: r.get(k) for k in ("skill","metric","metric_source","metric_note","epic_loss","imagined_return","imagined_std","method","candidates_scored","env_samples","elapsed_ms","library","id") if k in r}, indent=2))'
