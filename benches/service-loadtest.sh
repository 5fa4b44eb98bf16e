#!/usr/bin/env bash
# The service benchmark of issue 4: a real `causalnav serve` on loopback (SQLite in a temp dir),
# the quickstart dataset, a plan job over a 64×64 grid (4096 supporting states), then
# `causalnav loadtest` for GetAction (64 callers) and StreamActions, each printing JSON.
# Usage: [BIN=path/to/causalnav] benches/service-loadtest.sh [duration-seconds]   (after
# `cargo build --release`; BIN compares another build in the same run)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/causalnav}
DUR=${1:-10}
DIR=$(mktemp -d)
REST=127.0.0.1:18080
GRPC=127.0.0.1:15051
"$BIN" serve --insecure-no-auth --database-url "sqlite:$DIR/bench.db" \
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
for RPC in ${RPCS:-health-check get-action stream get-actions}; do
  "$BIN" loadtest --grpc-url "http://$GRPC" --policy bench4096 --rpc "$RPC" \
    --concurrency 64 --duration-secs "$DUR" --state 0,0 --spread 2 --feature 0.6
done
