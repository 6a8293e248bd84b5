#!/usr/bin/env bash
# The main job (README "The two commands"): set up ONNX Runtime, build, start
# the service on the bundled models, send it frames, show what came back,
# then keep serving until ctrl-c. `--once` stops after the demo.
set -euo pipefail
cd "$(dirname "$0")/.."
once=false
[ "${1:-}" = "--once" ] && once=true

scripts/setup-ort.sh
cargo build --release --locked --bin wysiwyd
bin="${CARGO_TARGET_DIR:-target}/release/wysiwyd"
grpc=${WYSIWYD_GRPC_ADDR:-127.0.0.1:50051}
http=${WYSIWYD_HTTP_ADDR:-127.0.0.1:8080}

"$bin" serve --grpc-addr "$grpc" --http-addr "$http" &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true' EXIT

echo
echo "== the synthetic reference frame over gRPC (5 frames, unary) =="
"$bin" send --grpc "http://$grpc" --reference --count 5

kitti=../shared/data/kitti/training
if [ -d "$kitti" ]; then
  echo
  echo "== KITTI frame 000001 with masks derived from its labelled boxes =="
  "$bin" send --grpc "http://$grpc" --kitti "$kitti" --frame 000001 --masks-from-boxes
fi

if command -v curl >/dev/null 2>&1; then
  echo
  echo "== readiness and a few metrics (http://$http) =="
  curl -s -o /dev/null -w "GET /health/ready -> %{http_code}\n" "http://$http/health/ready"
  curl -s "http://$http/metrics" | grep -E '^wysiwyd_(requests_total|instances_total|frame_duration_seconds_(sum|count))' || true
fi

if $once; then
  exit 0
fi
echo
echo "serving on grpc://$grpc and http://$http (ctrl-c to stop)"
wait "$server"
