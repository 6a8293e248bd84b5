#!/usr/bin/env bash
# The soak run (README "Reliability and security"): spawns `wysiwyd serve`
# on free loopback ports and runs `wysiwyd-bench --soak` against it: the
# saturation throughput first, then DURATION seconds at LOAD_PCT % of it over
# gRPC unary, gRPC stream and HTTP JSON, with a bad frame every 100 and a
# client disconnect every 500; every answer checked against a single-frame
# run of the same input, the server's RSS and open fds sampled from /proc.
# Then SIGTERM: the server must drain and exit 0.
#
#   scripts/soak.sh [DURATION] [-- extra `wysiwyd serve` flags]
#
# Environment: WYSIWYD_BIN, WYSIWYD_BENCH_BIN (default target/release/...;
# build them with `cargo build --release -p wysiwyd --bin wysiwyd` and `cargo build --release -p
# wysiwyd-bench --bin wysiwyd-bench`), OUT (default /tmp/soak), LOAD_PCT (80), FRAMES (the bench's
# input flags, default `--synthetic 4`).
set -euo pipefail
cd "$(dirname "$0")/.."
DURATION=600
if [[ -n "${1:-}" && "${1:-}" != "--" ]]; then DURATION=$1; shift; fi
[[ "${1:-}" == "--" ]] && shift
TARGET_DIR=${CARGO_TARGET_DIR:-target}
BIN=${WYSIWYD_BIN:-$TARGET_DIR/release/wysiwyd}
BENCH=${WYSIWYD_BENCH_BIN:-$TARGET_DIR/release/wysiwyd-bench}
OUT=${OUT:-/tmp/soak}
LOAD_PCT=${LOAD_PCT:-80}
FRAMES=${FRAMES:---synthetic 4}
mkdir -p "$OUT"

# shellcheck source=scripts/lib/serve.sh
. scripts/lib/serve.sh
GRPC=$(free_port)
HTTP=$(free_port)
"$BIN" serve --grpc-addr "127.0.0.1:$GRPC" --http-addr "127.0.0.1:$HTTP" "$@" >"$OUT/server.log" 2>&1 &
PID=$!
cleanup() {
  kill "$PID" 2>/dev/null || true
  wait "$PID" 2>/dev/null || true
}
trap cleanup EXIT
wait_ready "$PID" "$HTTP" "$OUT/server.log"

echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
status=0
# shellcheck disable=SC2086
"$BENCH" --soak "$DURATION" --soak-pid "$PID" --soak-load-pct "$LOAD_PCT" \
  --target "grpc://127.0.0.1:$GRPC" --target "http://127.0.0.1:$HTTP" $FRAMES \
  --json "$OUT/soak.json" | tee "$OUT/soak.txt" || status=$?
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
kill -TERM "$PID"
if wait "$PID"; then
  echo "server drained and exited 0 ($(grep -c '' "$OUT/server.log") log lines in $OUT/server.log)"
else
  echo "server exited $? after SIGTERM"; status=1
fi
trap - EXIT
exit "$status"
