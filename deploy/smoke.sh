#!/usr/bin/env bash
# Smoke test of the container image: build it, run it, wait for readiness,
# send the reference frame and a KITTI frame with the image's own `wysiwyd
# send`, check /metrics counted them, SIGTERM it and check it drained and
# exited 0. Prints the image size, the start-to-ready time and the frames'
# timings. The container is removed on any exit.
#
# Usage: deploy/smoke.sh [--full] [--local-base] [--no-build]
#   (default)     the `runtime-prebuilt` target: copies target/release/wysiwyd
#                 and .ort/ from the repository (build them first:
#                 `cargo build --release --locked --bin wysiwyd`,
#                 `scripts/setup-ort.sh`). A release build of the workspace
#                 inside the container takes more than 15 minutes on a
#                 2-core machine, so this is what runs here.
#   --full        the default target `runtime`: compiles in the container
#                 (needs RUST_IMAGE, by default rust:1.95-bookworm, pullable).
#   --local-base  for machines with no registry: makes a distroless-like
#                 Debian bookworm base (glibc, libgcc, libstdc++, tzdata) with
#                 mmdebstrap once and builds on it instead of
#                 gcr.io/distroless/cc-debian12.
#   --no-build    run the image already tagged $IMAGE.
#
# Environment: ENGINE (podman or docker; default: podman if installed, else
# docker), IMAGE (default localhost/wysiwyd:smoke), GRPC_PORT (50151),
# HTTP_PORT (8180), KITTI (../shared/data/kitti/training; skipped with a
# message when absent), READY_TIMEOUT_S (120), RUST_IMAGE, RUNTIME_IMAGE.
set -euo pipefail
cd "$(dirname "$0")/.."

TARGET=runtime-prebuilt
LOCAL_BASE=0
BUILD=1
for arg in "$@"; do
  case "$arg" in
    --full) TARGET=runtime ;;
    --local-base) LOCAL_BASE=1 ;;
    --no-build) BUILD=0 ;;
    *) echo "unknown argument: $arg" >&2; exit 2 ;;
  esac
done

ENGINE=${ENGINE:-$(command -v podman >/dev/null && echo podman || echo docker)}
IMAGE=${IMAGE:-localhost/wysiwyd:smoke}
GRPC_PORT=${GRPC_PORT:-50151}
HTTP_PORT=${HTTP_PORT:-8180}
KITTI=${KITTI:-../shared/data/kitti/training}
READY_TIMEOUT_S=${READY_TIMEOUT_S:-120}
LOCAL_BASE_IMAGE=localhost/wysiwyd-cc-base:bookworm
NAME="wysiwyd-smoke-$$"
HTTP="http://127.0.0.1:${HTTP_PORT}"
GRPC="http://127.0.0.1:${GRPC_PORT}"

# podman: crun fails on some kernels' cgroups, and podman's default ulimits
# can exceed what the host allows; runc with explicit limits works on both.
if [ "$ENGINE" = podman ]; then
  BUILD_CMD=(podman build --isolation chroot --format docker)  # docker format keeps HEALTHCHECK
  RUN_CMD=(podman --runtime runc run --ulimit nofile=10000:10000 --ulimit nproc=1000:1000)
  EXEC_CMD=(podman --runtime runc exec)
else
  BUILD_CMD=(docker build)
  RUN_CMD=(docker run)
  EXEC_CMD=(docker exec)
fi

fail() { echo "SMOKE FAIL: $*" >&2; exit 1; }
now() { date +%s.%N; }
elapsed_ms() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.0f", (b - a) * 1000 }'; }

cleanup() {
  "$ENGINE" rm -f "$NAME" >/dev/null 2>&1 || true
  rm -f /tmp/"$NAME"-build.log /tmp/"$NAME"-run.log
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- build -------------------------------------------------------------------
if [ "$BUILD" = 1 ]; then
  build_args=()
  if [ "$LOCAL_BASE" = 1 ]; then
    if ! "$ENGINE" image inspect "$LOCAL_BASE_IMAGE" >/dev/null 2>&1; then
      command -v mmdebstrap >/dev/null || fail "--local-base needs mmdebstrap (apt-get install -y mmdebstrap)"
      tmp=$(mktemp -d)
      # `extract` unpacks the packages and runs no maintainer script: the
      # files of distroless/cc (glibc, libgcc, libstdc++, tzdata) and no
      # shell, no package manager.
      mmdebstrap --quiet --variant=extract --include=libc6,libgcc-s1,libstdc++6,tzdata,netbase \
        --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-exclude=/usr/share/man/*' \
        --dpkgopt='path-exclude=/usr/share/locale/*' bookworm "$tmp/base.tar"
      "$ENGINE" import "$tmp/base.tar" "$LOCAL_BASE_IMAGE" >/dev/null 2>&1
      rm -rf "$tmp"
    fi
    build_args+=(--build-arg "RUNTIME_IMAGE=$LOCAL_BASE_IMAGE")
  fi
  [ -n "${RUST_IMAGE:-}" ] && build_args+=(--build-arg "RUST_IMAGE=$RUST_IMAGE")
  [ -n "${RUNTIME_IMAGE:-}" ] && build_args+=(--build-arg "RUNTIME_IMAGE=$RUNTIME_IMAGE")
  if [ "$TARGET" = runtime-prebuilt ]; then
    [ -x target/release/wysiwyd ] || fail "target/release/wysiwyd missing: cargo build --release --locked --bin wysiwyd"
    ls .ort/libonnxruntime.so.* >/dev/null 2>&1 || fail ".ort/ missing: scripts/setup-ort.sh"
  fi
  version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n1)
  contract=$(sed -n 's/^# Model contract `\(.*\)`/\1/p' docs/model-contract.md)
  revision=$(git rev-parse HEAD 2>/dev/null || echo unknown)
  source_url=$(git config --get remote.origin.url 2>/dev/null || echo unknown)
  t0=$(now)
  nice -n 19 "${BUILD_CMD[@]}" -f deploy/Dockerfile --target "$TARGET" -t "$IMAGE" \
    --build-arg "VERSION=$version" --build-arg "CONTRACT=$contract" \
    --build-arg "REVISION=$revision" --build-arg "SOURCE=$source_url" \
    "${build_args[@]}" . >/tmp/"$NAME"-build.log 2>&1 || { tail -n 40 /tmp/"$NAME"-build.log; fail "image build failed"; }
  echo "built $IMAGE (target $TARGET) in $(elapsed_ms "$t0" "$(now)") ms"
fi

size_bytes=$("$ENGINE" image inspect --format '{{.Size}}' "$IMAGE")
label_contract=$("$ENGINE" image inspect --format '{{index .Config.Labels "io.wysiwyd.model-contract"}}' "$IMAGE")
label_version=$("$ENGINE" image inspect --format '{{index .Config.Labels "org.opencontainers.image.version"}}' "$IMAGE")
image_user=$("$ENGINE" image inspect --format '{{.Config.User}}' "$IMAGE")
case "$image_user" in "" | 0 | 0:* | root | root:*) fail "image runs as root (User=$image_user)" ;; esac

# --- run ---------------------------------------------------------------------
mounts=()
kitti_in=""
if [ -d "$KITTI" ]; then
  mounts=(-v "$(cd "$KITTI" && pwd):/data/kitti:ro")
  kitti_in=/data/kitti
else
  echo "KITTI frames not found at $KITTI: the KITTI frame is skipped"
fi
t_start=$(now)
"${RUN_CMD[@]}" -d --name "$NAME" --network host "${mounts[@]}" \
  -e WYSIWYD_GRPC_ADDR="127.0.0.1:${GRPC_PORT}" -e WYSIWYD_HTTP_ADDR="127.0.0.1:${HTTP_PORT}" \
  -e WYSIWYD_DRAIN_TIMEOUT_S=10 "$IMAGE" serve >/dev/null 2>/tmp/"$NAME"-run.log \
  || { cat /tmp/"$NAME"-run.log; fail "container did not start"; }
# (podman without systemd logs that it cannot schedule the HEALTHCHECK timer;
# the check itself is run below with `podman healthcheck run`.)

# Readiness: HTTP /health/ready turns 200 once both models are loaded and warmed.
ready=0
deadline=$(( $(date +%s) + READY_TIMEOUT_S ))
while [ "$(date +%s)" -lt "$deadline" ]; do
  if [ "$("$ENGINE" inspect --format '{{.State.Running}}' "$NAME" 2>/dev/null)" != true ]; then
    "$ENGINE" logs "$NAME" 2>&1 | tail -n 30
    fail "container exited before it was ready"
  fi
  if curl -fsS -o /dev/null "$HTTP/health/ready" 2>/dev/null; then ready=1; break; fi
  sleep 0.1
done
t_ready=$(now)
[ "$ready" = 1 ] || { "$ENGINE" logs "$NAME" 2>&1 | tail -n 30; fail "not ready after ${READY_TIMEOUT_S} s"; }
ready_ms=$(elapsed_ms "$t_start" "$t_ready")
echo "ready after $ready_ms ms (container start to /health/ready 200)"

curl -fsS -o /dev/null "$HTTP/health/live" || fail "/health/live not 200"
info=$(curl -fsS "$HTTP/v1/info") || fail "/v1/info failed"
case "$info" in *"\"$label_contract"*) ;; *) fail "label io.wysiwyd.model-contract=$label_contract is not the served contract: $info" ;; esac

# The image's HEALTHCHECK (`wysiwyd health`, the grpc.health.v1 client).
if "${EXEC_CMD[@]}" "$NAME" /usr/local/bin/wysiwyd health --help >/dev/null 2>&1; then
  "${EXEC_CMD[@]}" "$NAME" /usr/local/bin/wysiwyd health --grpc "$GRPC" --timeout-ms 3000 || fail "wysiwyd health failed on a ready server"
  if [ "$ENGINE" = podman ]; then
    podman --runtime runc healthcheck run "$NAME" || fail "the image's HEALTHCHECK failed on a ready server"
  fi
  health_status=passed
else
  health_status="skipped (this binary has no 'health' subcommand yet)"
fi
echo "HEALTHCHECK (wysiwyd health): $health_status"

# --- frames ------------------------------------------------------------------
frames=0
echo "--- reference frame"
"${EXEC_CMD[@]}" "$NAME" /usr/local/bin/wysiwyd send --grpc "$GRPC" --reference || fail "send --reference failed"
frames=$((frames + 1))
if [ -n "$kitti_in" ]; then
  echo "--- KITTI frame 000001 (masks derived from the 3D boxes)"
  "${EXEC_CMD[@]}" "$NAME" /usr/local/bin/wysiwyd send --grpc "$GRPC" --kitti "$kitti_in" --frame 000001 --masks-from-boxes \
    || fail "send --kitti failed"
  frames=$((frames + 1))
fi

# --- metrics -----------------------------------------------------------------
metrics=$(curl -fsS "$HTTP/metrics") || fail "/metrics failed"
served=$(printf '%s\n' "$metrics" | awk '/^wysiwyd_requests_total\{/ && /transport="grpc_unary"/ && /outcome="ok"/ { s += $NF } END { print s + 0 }')
[ "$served" = "$frames" ] || fail "wysiwyd_requests_total{transport=grpc_unary,outcome=ok} is $served, sent $frames frames"
grep -q '^wysiwyd_frame_duration_seconds_count{transport="grpc_unary"}' <<<"$metrics" || fail "no wysiwyd_frame_duration_seconds for grpc"
echo "metrics: wysiwyd_requests_total{transport=\"grpc_unary\",outcome=\"ok\"} = $served (sent $frames)"

# Peak resident memory so far (VmHWM of the server process, seen from the host).
pid=$("$ENGINE" inspect --format '{{.State.Pid}}' "$NAME")
peak_rss=$(awk '/^VmHWM:/ { printf "%.0f MB", $2 / 1024 }' "/proc/$pid/status" 2>/dev/null || echo unknown)
echo "peak RSS after the frames: $peak_rss"

# --- drain -------------------------------------------------------------------
t_term=$(now)
"$ENGINE" kill --signal TERM "$NAME" >/dev/null
code=$("$ENGINE" wait "$NAME")
t_exit=$(now)
logs=$("$ENGINE" logs "$NAME" 2>&1)
[ "$code" = 0 ] || { printf '%s\n' "$logs" | tail -n 20; fail "exit code $code after SIGTERM"; }
grep -q 'drained' <<<"$logs" || { printf '%s\n' "$logs" | tail -n 20; fail "no 'drained' in the logs"; }
echo "SIGTERM: drained, exit code 0 after $(elapsed_ms "$t_term" "$t_exit") ms"

echo "=== smoke passed"
echo "engine:         $ENGINE ($TARGET target)"
echo "image:          $IMAGE  $(awk -v b="$size_bytes" 'BEGIN { printf "%.1f MB", b / 1e6 }')  (version $label_version, contract $label_contract, user $image_user)"
echo "start-to-ready: $ready_ms ms"
echo "frames served:  $frames"
echo "peak RSS:       $peak_rss"
