#!/usr/bin/env bash
# The service benchmark of issue 4: a real `causalnav serve` on loopback (SQLite in a temp dir),
# the quickstart dataset, a plan job over a 64×64 grid (4096 supporting states), then
# `causalnav loadtest` for GetAction (64 callers) and StreamActions, each printing JSON.
# Usage: [BIN=path/to/causalnav] [RPCS="health-check get-action"] [ROUNDS=n] [SPLIT=1]
#        benches/service-loadtest.sh [duration-seconds]
# (after `cargo build --release`; BIN compares another build in the same run). ROUNDS repeats
# the RPCs in turn, so each ratio to the health-check baseline comes from neighbouring minutes
# of the same machine; a summary per round goes to stderr. SPLIT=1 pins the server to the first
# core and the load generator to the second (`taskset`), the nearest this machine comes to a
# client on its own host: the two no longer preempt each other, so the tails are the server's,
# and the ratio to the health check is the ratio of the server's own costs per call.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/causalnav}
DUR=${1:-10}
DIR=$(mktemp -d)
REST=127.0.0.1:18080
GRPC=127.0.0.1:15051
SERVER_CPU=() CLIENT_CPU=()
if [ "${SPLIT:-0}" = 1 ]; then
  [ "$(nproc)" -ge 2 ] || { echo "SPLIT=1 needs two cores" >&2; exit 1; }
  SERVER_CPU=(taskset -c 0) CLIENT_CPU=(taskset -c 1)
fi
"${SERVER_CPU[@]}" "$BIN" serve --insecure-no-auth --database-url "sqlite:$DIR/bench.db" \
  --rest-addr "$REST" --grpc-addr "$GRPC" --log warn > "$DIR/serve.log" 2>&1 &
SERVER=$!
trap 'kill $SERVER 2>/dev/null; wait $SERVER 2>/dev/null; rm -rf "$DIR"' EXIT
for _ in $(seq 100); do curl -sf "http://$REST/healthz" > /dev/null && break; sleep 0.1; done

DATASET=$(curl -sf "http://$REST/v1/datasets" -H 'content-type: application/json' \
  -d @examples/schema.json | sed -E 's/.*"id":"([^"]+)".*/\1/')
curl -sf "http://$REST/v1/datasets/$DATASET/transitions" -H 'content-type: application/x-ndjson' \
  --data-binary @examples/track.ndjson > /dev/null
JOB=$(sed -e "s/DATASET_ID/$DATASET/" -e 's/"n": 256/"n": 4096/' -e 's/"quickstart"/"bench4096"/' \
  -e 's/"max_iterations": 30/"max_iterations": 8/' examples/plan-job.json |
  curl -sf "http://$REST/v1/jobs" -H 'content-type: application/json' -d @- |
  sed -E 's/.*"id":"([^"]+)".*/\1/')
echo "plan job $JOB (4096 supporting states)..." >&2
while :; do
  STATUS=$(curl -sf "http://$REST/v1/jobs/$JOB" | sed -E 's/.*"status":"([a-z]+)".*/\1/')
  case "$STATUS" in
    succeeded) break ;;
    failed | cancelled) curl -s "http://$REST/v1/jobs/$JOB" >&2; exit 1 ;;
  esac
  sleep 1
done
curl -sf "http://$REST/v1/policies/bench4096" >&2; echo >&2
# health-check first: the trivial RPC on the same server, the baseline of the others.
for ROUND in $(seq "${ROUNDS:-1}"); do
  for RPC in ${RPCS:-health-check get-action stream get-actions}; do
    "${CLIENT_CPU[@]}" "$BIN" loadtest --grpc-url "http://$GRPC" --policy bench4096 --rpc "$RPC" \
      --concurrency 64 --duration-secs "$DUR" --state 0,0 --spread 2 --feature 0.6 |
      tee -a "$DIR/reports.json"
  done
done
# One line per run: its rate against the round's health-check, its tail, and the steal.
awk -F': ' '
  /^  "rpc"/ { gsub(/[",]/, "", $2); rpc = $2 }
  /^  "qps"/ { gsub(/,/, "", $2); qps = $2 + 0; if (rpc == "health-check") { base = qps; round++ } }
  /^  "p99_us"/ { gsub(/,/, "", $2); p99 = $2 / 1000 }
  /^  "p999_us"/ { gsub(/,/, "", $2); p999 = $2 / 1000 }
  /^  "max_us"/ { gsub(/,/, "", $2); mx = $2 / 1000 }
  /^    "steal"/ { gsub(/,/, "", $2); steal = $2 + 0 }
  /^}/ {
    ratio = base > 0 ? sprintf("%.2f", qps / base) : "-"
    printf "round %d %-13s %8.0f req/s  %s of health-check  p99 %.1f ms  p99.9 %.1f ms  max %.1f ms  steal %.2f\n", round, rpc, qps, ratio, p99, p999, mx, steal
  }' "$DIR/reports.json" >&2
