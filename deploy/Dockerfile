# wysiwyd service image: the binary, the bundled models and ONNX Runtime's
# shared library, on a base with glibc and libstdc++ (ONNX Runtime is C++), run
# as a non-root user. deploy/README.md has the commands.
#
# Two ways to build it (context = the repository root):
#
#   full build, anywhere with registry access (the default target, `runtime`):
#     docker build -f deploy/Dockerfile -t wysiwyd .
#
#   runtime only, from a binary built on the host (`runtime-prebuilt`): copies
#   target/release/wysiwyd and .ort/ from the context and compiles nothing.
#   The binary must be built against the runtime base's glibc (Debian bookworm,
#   2.36) or an older one. deploy/smoke.sh uses this target, because a release
#   build of the workspace inside the container takes more than 15 minutes on
#   a 2-core machine:
#     cargo build --release --locked --bin wysiwyd && scripts/setup-ort.sh
#     docker build -f deploy/Dockerfile --target runtime-prebuilt -t wysiwyd .
#
# The base images are build arguments because some builders have no registry
# (deploy/smoke.sh makes a local Debian base with mmdebstrap). RUNTIME_IMAGE
# must provide glibc >= 2.36 and libstdc++ and nothing else: the runtime stages
# run no command in it (no shell, no useradd), so a distroless base works.
ARG RUST_IMAGE=rust:1.95-bookworm
ARG RUNTIME_IMAGE=gcr.io/distroless/cc-debian12:nonroot
# Must match scripts/setup-ort.sh, which fetches the library from its PyPI wheel.
ARG ORT_VERSION=1.32.0

# --- planner: the dependency-only skeleton of the workspace ------------------
# Whatever changes in the sources, this stage's output changes only with a
# manifest or Cargo.lock, so the `deps` layer below stays cached.
FROM ${RUST_IMAGE} AS planner
WORKDIR /src
# python3 is in the default (buildpack-deps based) rust image; install it on a slim one.
RUN command -v python3 >/dev/null || (apt-get update && apt-get install -y --no-install-recommends python3-minimal)
COPY . .
RUN cargo metadata --no-deps --format-version 1 --locked \
      | python3 deploy/cargo_skeleton.py /src /skeleton

# --- ort: ONNX Runtime from its PyPI wheel, as on a developer machine ---------
FROM ${RUST_IMAGE} AS ort
ARG ORT_VERSION
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-pip \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY scripts/setup-ort.sh scripts/setup-ort.sh
RUN scripts/setup-ort.sh && test -f .ort/libonnxruntime.so.${ORT_VERSION}

# --- deps: every registry dependency, compiled against stub sources -----------
FROM ${RUST_IMAGE} AS deps
WORKDIR /src
COPY --from=planner /skeleton/ ./
RUN cargo build --release --locked --bin wysiwyd

# --- build: the real sources over the compiled dependencies -------------------
FROM deps AS build
COPY . .
# The stubs were compiled moments ago; sources copied from the context keep
# their (older) modification times, and cargo decides freshness by mtime, so
# touch them or it would keep the stub binary.
RUN find . -path ./target -prune -o -type f -exec touch {} + \
 && cargo build --release --locked --bin wysiwyd \
 && mkdir -p /out && cp target/release/wysiwyd /out/wysiwyd

# --- runtime-base: everything but the binary and the library ------------------
FROM ${RUNTIME_IMAGE} AS runtime-base
ARG ORT_VERSION
ARG VERSION=unknown
ARG CONTRACT=unknown
ARG SOURCE=unknown
ARG REVISION=unknown
LABEL org.opencontainers.image.title="wysiwyd" \
      org.opencontainers.image.description="Densifies lidar point clouds on foreground objects (gRPC + HTTP)" \
      org.opencontainers.image.licenses="Apache-2.0" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.source="${SOURCE}" \
      org.opencontainers.image.revision="${REVISION}" \
      io.wysiwyd.model-contract="${CONTRACT}" \
      io.wysiwyd.onnxruntime-version="${ORT_VERSION}"
COPY models/ifst.onnx models/mdcnet.onnx models/README.md /opt/wysiwyd/models/
# Listen on every interface inside the container (the binary's default is
# loopback); the orchestrator decides what is reachable.
ENV WYSIWYD_ORT_LIB=/opt/wysiwyd/lib/libonnxruntime.so.${ORT_VERSION} \
    WYSIWYD_MODELS=/opt/wysiwyd/models \
    WYSIWYD_GRPC_ADDR=0.0.0.0:50051 \
    WYSIWYD_HTTP_ADDR=0.0.0.0:8080 \
    RUST_LOG=info
# Numeric, so Kubernetes' runAsNonRoot can verify it without /etc/passwd.
USER 10001:10001
EXPOSE 50051 8080
# SIGTERM starts the drain: readiness goes false, in-flight frames finish
# (up to WYSIWYD_DRAIN_TIMEOUT_S), then the process exits 0.
STOPSIGNAL SIGTERM
# Exec form: the base may have no shell. `wysiwyd health` is a
# grpc.health.v1 client: exit 0 when the server answers SERVING. With no
# --grpc it checks the address serve listens on (WYSIWYD_GRPC_ADDR), so the
# check follows a port changed at run time.
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
  CMD ["/usr/local/bin/wysiwyd", "health", "--timeout-ms", "3000"]
ENTRYPOINT ["/usr/local/bin/wysiwyd"]
CMD ["serve"]

# --- runtime-prebuilt: the host's binary and library (see the top) ------------
FROM runtime-base AS runtime-prebuilt
ARG ORT_VERSION
COPY .ort/libonnxruntime.so.${ORT_VERSION} /opt/wysiwyd/lib/libonnxruntime.so.${ORT_VERSION}
COPY target/release/wysiwyd /usr/local/bin/wysiwyd

# --- runtime: built here (the default target; keep it last) -------------------
FROM runtime-base AS runtime
ARG ORT_VERSION
COPY --from=ort /src/.ort/libonnxruntime.so.${ORT_VERSION} /opt/wysiwyd/lib/libonnxruntime.so.${ORT_VERSION}
COPY --from=build /out/wysiwyd /usr/local/bin/wysiwyd
