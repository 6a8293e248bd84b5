#!/usr/bin/env bash
# The overload run (README "Under load"): spawns `wysiwyd serve` on free
# loopback ports, samples its RSS (/proc/<pid>/status VmRSS) every second,
# measures the closed loop at 1 and 8 in flight, then drives an open-loop
# Poisson load at FACTOR x the 8-in-flight throughput for DURATION seconds,
# and prints the RSS of the first and last 10 s of that run.
#
#   scripts/overload.sh [-- extra `wysiwyd serve` flags]
#
# Environment: WYSIWYD_BIN, WYSIWYD_BENCH_BIN (default target/release/...),
# OUT (default /tmp/overload), DURATION (60), FACTOR (2), DEADLINE_MS (0 =
# none; `auto` = DEADLINE_X x the unloaded p99 measured at 1 in flight in
# the same run, so the run means the same on a fast or a slow machine),
# DEADLINE_X (2), GRPC_TIMEOUT (1 = the open loop also sends the deadline
# as each call's grpc-timeout, as gRPC clients do, so the server can refuse
# a call at its headers, unread; 0 = options.deadline_ms only), RATE (frames/s; default FACTOR x the saturation measured
# in the same run: set it and DEADLINE_MS to compare two binaries at the
# same load on a machine whose speed drifts), BENCH_ARGS (extra
# wysiwyd-bench flags for the open-loop level), ADMISSION_LOG (1 = the
# server logs one JSON event per frame, target wysiwyd::admission, and
# scripts/admission_report.py summarises the open loop's into
# $OUT/admission.json). At the end it prints the server's refusal and
# degradation counters and its predicted-vs-actual ratio (from /metrics),
# then measures the 8-in-flight saturation again: the machine's speed can
# drift during the run, and the goodput is quoted against both.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${WYSIWYD_BIN:-target/release/wysiwyd}
BENCH=${WYSIWYD_BENCH_BIN:-target/release/wysiwyd-bench}
OUT=${OUT:-/tmp/overload}
DURATION=${DURATION:-60}
FACTOR=${FACTOR:-2}
DEADLINE_MS=${DEADLINE_MS:-0}
DEADLINE_X=${DEADLINE_X:-2}
[[ "${1:-}" == "--" ]] && shift
mkdir -p "$OUT"
SERVE_LOG=()
if [[ "${ADMISSION_LOG:-0}" == 1 ]]; then
  SERVE_LOG=(--log-format json)
  export RUST_LOG="${RUST_LOG:-info},wysiwyd::admission=debug"
fi

# shellcheck source=scripts/lib/serve.sh
. scripts/lib/serve.sh
GRPC=$(free_port)
HTTP=$(free_port)
"$BIN" serve --grpc-addr "127.0.0.1:$GRPC" --http-addr "127.0.0.1:$HTTP" "${SERVE_LOG[@]}" "$@" >"$OUT/server.log" 2>&1 &
PID=$!
SAMPLER=
cleanup() {
  [[ -n "$SAMPLER" ]] && kill "$SAMPLER" 2>/dev/null || true
  kill "$PID" 2>/dev/null || true
  wait "$PID" 2>/dev/null || true
}
trap cleanup EXIT
wait_ready "$PID" "$HTTP" "$OUT/server.log"

# One line a second: unix time (ms), VmRSS (kB) and the frame limit in force.
(while kill -0 "$PID" 2>/dev/null; do
  echo "$(date +%s%3N) $(awk '/VmRSS/ {print $2}' "/proc/$PID/status" 2>/dev/null)" \
    "$(curl -s "http://127.0.0.1:$HTTP/metrics" | awk '/^wysiwyd_in_flight_limit / {print $2}')"
  sleep 1
done) >"$OUT/rss.txt" &
SAMPLER=$!

echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
"$BENCH" --target "grpc://127.0.0.1:$GRPC" --reference --concurrency 1,8 --duration 5 --warmup 1 \
  --max-windows 3 --json "$OUT/closed.json" | tee "$OUT/closed.txt"
SAT=$(jq '[.levels[] | select(.concurrency == 8) | .throughput_fps][0]' "$OUT/closed.json")
RATE=${RATE:-$(python3 -c "print(round($FACTOR * $SAT, 1))")}
if [[ "$DEADLINE_MS" == auto ]]; then
  P99=$(jq '[.levels[] | select(.concurrency == 1) | .p99_ms][0]' "$OUT/closed.json")
  DEADLINE_MS=$(python3 -c "print(round($DEADLINE_X * $P99))")
  echo "deadline $DEADLINE_MS ms = $DEADLINE_X x the unloaded p99 ($P99 ms)"
fi
CALL_DEADLINE=()
if [[ "$DEADLINE_MS" != 0 && "${GRPC_TIMEOUT:-1}" == 1 ]]; then
  CALL_DEADLINE=(--grpc-timeout)
fi
echo "saturation $SAT frames/s -> open loop at $RATE/s ($(python3 -c "print(round($RATE / $SAT, 2))") x) for $DURATION s"
START=$(date +%s%3N)
# shellcheck disable=SC2086
"$BENCH" --target "grpc://127.0.0.1:$GRPC" --reference --rate "$RATE" --arrivals poisson \
  --duration "$DURATION" --warmup 0 --max-windows 1 --deadline-ms "$DEADLINE_MS" --max-in-flight 1024 \
  "${CALL_DEADLINE[@]}" ${BENCH_ARGS:-} --json "$OUT/open.json" | tee "$OUT/open.txt"
END=$(date +%s%3N)
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
python3 - "$OUT/rss.txt" "$START" "$END" <<'EOF'
import sys, statistics
path, start, end = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
lines = [l.split() for l in open(path)]
rows = [(int(f[0]), int(f[1])) for f in lines if len(f) >= 2]
limits = [(int(f[0]), float(f[2])) for f in lines if len(f) == 3 and start <= int(f[0]) <= end]
run = [(t, kb) for t, kb in rows if start <= t <= end]
first = [kb for t, kb in run if t < start + 10_000]
last = [kb for t, kb in run if t > end - 10_000]
peak = max(kb for _, kb in rows)
if first and last:
    a, b = statistics.median(first) / 1024, statistics.median(last) / 1024
    print(f"RSS open loop: first 10 s median {a:.0f} MB, last 10 s {b:.0f} MB, growth {100 * (b - a) / a:+.1f} %, peak (whole run) {peak / 1024:.0f} MB")
if limits:
    v = [l for _, l in limits]
    last = [l for t, l in limits if t > end - 10_000]
    print(f"frame limit in force during the open loop: min {min(v):.0f}, median {statistics.median(v):.0f}, max {max(v):.0f}, last 10 s median {statistics.median(last) if last else v[-1]:.0f}")
EOF
echo "server counters after the run (/metrics):"
curl -s "http://127.0.0.1:$HTTP/metrics" |
  grep -E '^wysiwyd_(in_flight_limit|refusals_total|degraded_instances_total|instances_total|deadline_outcomes_total|late_by_seconds_(sum|count)|prediction_ratio(_sum|_count)?|prediction_ratio\{quantile)' || true
if [[ "${ADMISSION_LOG:-0}" == 1 ]]; then
  echo "admission events of the open loop (scripts/admission_report.py):"
  python3 scripts/admission_report.py "$OUT/server.log" --last-seconds "$DURATION" --json "$OUT/admission.json"
fi
"$BENCH" --target "grpc://127.0.0.1:$GRPC" --reference --concurrency 8 --duration 5 --warmup 1 \
  --max-windows 3 --json "$OUT/closed_after.json" >"$OUT/closed_after.txt"
python3 - "$OUT" <<'EOF'
import json, sys
d = sys.argv[1]
sat = lambda f: [l["throughput_fps"] for l in json.load(open(f"{d}/{f}"))["levels"] if l["concurrency"] == 8][0]
before, after = sat("closed.json"), sat("closed_after.json")
o = json.load(open(f"{d}/open.json"))["levels"][0]
good = (o["ok"] if o.get("on_time") is None else o["on_time"]) / o["seconds"]
degraded = (o.get("degraded_frames") or 0) / o["seconds"]
print(f"saturation (8 in flight) before the open loop {before:.1f} frames/s, after {after:.1f} ({100 * (after - before) / before:+.0f} %);"
      f" goodput {good:.1f} frames/s on time = {100 * good / before:.0f} % of the first, {100 * good / after:.0f} % of the second"
      + (f" ({degraded:.1f}/s of them degraded)" if degraded else ""))
EOF
