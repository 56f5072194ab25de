#!/usr/bin/env bash
# The curl smoke run: the service end to end with only curl (and python for JSON).
# Starts `dualarm serve` on a temporary data dir and a free port, queues a smoke training run, waits for it,
# fetches its metrics and model, queues a recorded disturbance evaluation, waits for it, fetches an episode,
# checks that a create retried with its Idempotency-Key creates once and that a bad request gets 422, and stops
# the server. Exits non-zero with a message on any failure.
#   usage: scripts/smoke.sh [path/to/dualarm]   (default .venv/bin/dualarm)
set -euo pipefail

DUALARM=${1:-.venv/bin/dualarm}
PY=$(dirname "$DUALARM")/python
TMP=$(mktemp -d)
PORT=$("$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
BASE="http://127.0.0.1:$PORT"
SERVER_PID=""

fail() { echo "smoke: FAILED: $*" >&2; echo "--- server log (last 40 lines) ---" >&2; tail -n 40 "$TMP/server.log" >&2 || true; exit 1; }
cleanup() {
  if [ -n "$SERVER_PID" ] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -INT "$SERVER_PID"; wait "$SERVER_PID" 2>/dev/null || true
  fi
  rm -rf "$TMP"
}
trap cleanup EXIT
json() { "$PY" -c "import json, sys; d = json.load(sys.stdin); print($1)"; }
# curl_json METHOD PATH [BODY] -> body on stdout; fails unless the status is the expected one ($EXPECT, default 2xx)
call() {
  local method=$1 path=$2 body=${3:-} out status
  out="$TMP/resp"
  if [ -n "$body" ]; then
    status=$(curl -sS -o "$out" -w '%{http_code}' -X "$method" -H 'Content-Type: application/json' -d "$body" "$BASE$path") || fail "$method $path: curl error"
  else
    status=$(curl -sS -o "$out" -w '%{http_code}' -X "$method" "$BASE$path") || fail "$method $path: curl error"
  fi
  local want=${EXPECT:-2..}
  [[ $status =~ ^$want$ ]] || fail "$method $path: HTTP $status (wanted $want): $(head -c 500 "$out")"
  cat "$out"
}
wait_for() {  # wait_for PATH TIMEOUT_S: poll until status is finished; prints the final body
  local path=$1 timeout=$2 start=$SECONDS body status
  while true; do
    body=$(call GET "$path")
    status=$(echo "$body" | json 'd["status"]')
    case $status in succeeded) echo "$body"; return 0 ;; failed|cancelled) fail "$path ended $status: $(echo "$body" | json 'd.get("error")')" ;; esac
    (( SECONDS - start < timeout )) || fail "$path still $status after ${timeout}s"
    sleep 1
  done
}

echo "smoke: dualarm serve on $BASE (data in $TMP)"
DUALARM_DATA_DIR="$TMP/data" DUALARM_PORT=$PORT DUALARM_VISER_PORT=0 DUALARM_WORKERS=1 DUALARM_HEARTBEAT_S=1 DUALARM_POLL_S=0.5 \
  "$DUALARM" serve > "$TMP/server.log" 2>&1 &
SERVER_PID=$!
for _ in $(seq 1 60); do
  curl -sf "$BASE/api/health" > /dev/null 2>&1 && break
  kill -0 "$SERVER_PID" 2>/dev/null || fail "the server exited at start"
  sleep 0.5
done
call GET /api/health | json 'd["database"]' | grep -qx ok || fail "health: database not ok"

RUN=$(call POST /api/runs '{"action_space": "cartesian_impedance", "clearance_mm": 2, "seed": 0, "preset": "smoke"}' | json 'd["id"]')
echo "smoke: run $RUN queued"
FINAL=$(wait_for "/api/runs/$RUN" 300)
echo "smoke: run $RUN succeeded: $(echo "$FINAL" | json 'd["timesteps_done"]') env steps, progress $(echo "$FINAL" | json 'd["progress"]')"

POINTS=$(call GET "/api/runs/$RUN/metrics?name=eval/success_rate&max_points=100" | json 'len(d["points"])')
[ "$POINTS" -ge 1 ] || fail "no success-rate points"
call GET "/api/runs/$RUN/metrics?format=csv" | head -1 | grep -q '^name,env_steps,epoch,wall_time_s,value' || fail "metrics CSV header"
curl -sSf -o "$TMP/model.zip" "$BASE/api/runs/$RUN/model" || fail "model download"
"$PY" -c "import zipfile, sys; z = zipfile.ZipFile(sys.argv[1]); assert 'policy.pth' in z.namelist()" "$TMP/model.zip" || fail "the model is not an SB3 zip"
echo "smoke: $POINTS success-rate points, CSV, model ($(wc -c < "$TMP/model.zip") bytes)"

EVAL=$(call POST "/api/runs/$RUN/evaluations" '{"kind": "disturbance", "settings": [10, 30], "episodes": 2, "record": 1}' | json 'd["id"]')
DONE=$(wait_for "/api/evaluations/$EVAL" 300)
echo "smoke: evaluation $EVAL: $(echo "$DONE" | json '[(s["setting"], s["success_rate"]) for s in d["summary"]]')"
EPISODE=$(call GET "/api/runs/$RUN/episodes" | json 'd[0]["id"]')
STEPS=$(call GET "/api/episodes/$EPISODE" | json 'len(d["trajectory"]["action"])')
[ "$STEPS" -ge 1 ] || fail "episode $EPISODE has no steps"
echo "smoke: episode $EPISODE with $STEPS steps"

# A create retried with its Idempotency-Key creates nothing the second time.
KEYED() { curl -sS -X POST -H 'Content-Type: application/json' -H 'Idempotency-Key: smoke-retry-1' \
  -d '{"action_space": "joint_position", "clearance_mm": 2, "seed": 1, "preset": "smoke"}' "$BASE/api/runs" | json 'd["id"]'; }
FIRST=$(KEYED); SECOND=$(KEYED)
[ "$FIRST" = "$SECOND" ] || fail "a retried create with one Idempotency-Key made two runs ($FIRST, $SECOND)"
call POST "/api/runs/$FIRST/cancel" > /dev/null
echo "smoke: a create retried with its Idempotency-Key returned run $FIRST twice"

STUDY=$(call POST /api/studies '{"study": "smoke", "overrides": {"grid": {"action_space": ["joint_position"], "clearance_mm": [2.0]}}}' | json 'd["id"]')
for _ in $(seq 1 300); do
  STATUS=$(call GET "/api/studies/$STUDY" | json 'd["status"]')
  [ "$STATUS" = finished ] && break
  [ "$STATUS" = cancelled ] && fail "study $STUDY was cancelled"
  sleep 1
done
[ "$STATUS" = finished ] || fail "study $STUDY still $STATUS after 300 s"
PANELS=$(call GET "/api/studies/$STUDY/report" | json '",".join(k + "=" + p["verdict"] for k, p in d["panels"].items())')
# smoke runs learn nothing, and one action space compares with nothing: every verdict says so, none is refuted
[ "$PANELS" = "learning=inconclusive,disturbance=inconclusive,peg_offset=inconclusive,q_desired=inconclusive,transfer=inconclusive" ] \
  || fail "study report panels: $PANELS (every one should be inconclusive)"
call GET "/api/studies/$STUDY/report/peg_offset.csv" | head -1 | grep -q '^action_space,clearance_mm,offset_mm' || fail "study CSV header"
echo "smoke: study $STUDY (1 run, its 3 evaluations queued on success): $PANELS"

DETAIL=$(EXPECT=422 call POST /api/runs '{"action_space": "cartesian_impedance", "clearance_mm": 20, "seed": 0}' | json 'd["detail"][0]["loc"][-1]')
[ "$DETAIL" = clearance_mm ] || fail "the 422 does not name clearance_mm (named $DETAIL)"
EXPECT=404 call GET /api/runs/999999 > /dev/null
echo "smoke: bad input -> 422 naming $DETAIL; unknown id -> 404"
echo "smoke: OK"
