# Build: docker build -f deploy/Dockerfile -t wysiwyd .
# The image holds the binary, the bundled models and ONNX Runtime's shared
# library (taken from its PyPI wheel by scripts/setup-ort.sh, as on a dev machine).
FROM rust:1.95-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends python3-pip && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN scripts/setup-ort.sh && cargo build --release --locked --bin wysiwyd

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 wysiwyd
COPY --from=build /src/target/release/wysiwyd /usr/local/bin/wysiwyd
COPY --from=build /src/.ort/libonnxruntime.so.1.32.0 /opt/wysiwyd/lib/libonnxruntime.so.1.32.0
COPY --from=build /src/models /opt/wysiwyd/models
ENV WYSIWYD_ORT_LIB=/opt/wysiwyd/lib/libonnxruntime.so.1.32.0 \
    WYSIWYD_MODELS=/opt/wysiwyd/models \
    WYSIWYD_GRPC_ADDR=0.0.0.0:50051 \
    WYSIWYD_HTTP_ADDR=0.0.0.0:8080 \
    RUST_LOG=info
USER 10001
EXPOSE 50051 8080
# SIGTERM starts a graceful drain (readiness goes false first).
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/wysiwyd"]
CMD ["serve"]
