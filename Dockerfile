# syntax=docker/dockerfile:1
#
# The DEFT planning service, CPU image.
#
#   docker build -t deft:cpu .
#   docker run --rm -p 50051:50051 -p 9090:9090 deft:cpu
#
# Until the trained model lands in models/, build with the tiny test model (not a planner):
#   docker build --build-arg MODEL_SRC=tests/fixtures --build-arg MODEL_NAME=tiny-denoiser -t deft:tiny .
#
# The runtime stage (the last one) is also interpreted by scripts/runtime_tree.py, which assembles the
# same file tree from the local release build and starts the binary from it with only the image's
# environment: its COPY, ENV, USER, WORKDIR, EXPOSE, HEALTHCHECK and CMD lines are the one list of what
# the image holds (tested by deploy/tests/test_runtime_tree.py). Keep to plain COPY lines there.

ARG RUST_VERSION=1.95
ARG DEBIAN_RELEASE=bookworm
ARG ORT_VERSION=1.31.1

# ---- build: the release binary, dependencies cached in their own layer -------------------------------
FROM rust:${RUST_VERSION}-slim-${DEBIAN_RELEASE} AS build
WORKDIR /src
# Dependencies first: the manifests, the service's build script and the files it and the crates embed, with
# stand-in sources. This layer is rebuilt only when Cargo.toml, Cargo.lock, the proto or the robot
# files change.
COPY Cargo.toml Cargo.lock ./
COPY crates/core/Cargo.toml crates/core/
COPY crates/classical/Cargo.toml crates/classical/
COPY crates/diffusion/Cargo.toml crates/diffusion/
COPY crates/planning/Cargo.toml crates/planning/
COPY crates/view/Cargo.toml crates/view/
COPY crates/service/Cargo.toml crates/service/
COPY crates/bench/Cargo.toml crates/bench/
COPY crates/cli/Cargo.toml crates/cli/
COPY crates/service/build.rs crates/service/
COPY proto/ proto/
COPY models/panda.urdf models/panda.robot.json models/panda.surface-points.json models/
RUN mkdir -p src benches \
 && echo 'fn main() {}' > src/main.rs \
 && touch src/lib.rs \
 && for c in crates/*/; do mkdir -p "$c/src" && touch "$c/src/lib.rs"; done \
 && for b in $(awk '/^\[\[bench\]\]/{b=1;next} b&&/^name *=/{gsub(/"/,"",$3);print $3;b=0}' Cargo.toml); do \
      echo 'fn main() {}' > "benches/$b.rs"; done
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    cargo build --release --locked --bin deft \
 && rm -rf src crates/*/src
# The real sources (touched: COPY keeps the context's mtimes, which can be older than the stand-ins).
COPY src/ src/
COPY crates/ crates/
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    touch src/main.rs src/lib.rs crates/*/src/lib.rs \
 && cargo build --release --locked --bin deft \
 && ./target/release/deft --version

# ---- ort: libonnxruntime from the PyPI wheel (nothing is downloaded at run time) ----------------------
FROM python:3.11-slim-${DEBIAN_RELEASE} AS ort
ARG ORT_VERSION
RUN pip download --no-deps --only-binary=:all: --dest /wheel "onnxruntime==${ORT_VERSION}" \
 && python -m zipfile -e /wheel/onnxruntime-${ORT_VERSION}-*.whl /ort \
 && test -f /ort/onnxruntime/capi/libonnxruntime.so.${ORT_VERSION}

# ---- runtime: slim, non-root -------------------------------------------------------------------------
FROM debian:${DEBIAN_RELEASE}-slim AS runtime
ARG ORT_VERSION
# The model: <MODEL_SRC>/<MODEL_NAME>.json (the card) and the ONNX file it names, <MODEL_NAME>.onnx.
ARG MODEL_SRC=models
ARG MODEL_NAME=deft-panda
RUN groupadd --system --gid 10001 deft \
 && useradd --system --uid 10001 --gid 10001 --no-create-home --home-dir /nonexistent \
      --shell /usr/sbin/nologin deft
COPY --from=build /src/target/release/deft /opt/deft/bin/deft
COPY --from=ort /ort/onnxruntime/capi/libonnxruntime.so.${ORT_VERSION} /opt/deft/lib/
COPY models/panda.urdf models/panda.robot.json /opt/deft/models/
COPY ${MODEL_SRC}/${MODEL_NAME}.json ${MODEL_SRC}/${MODEL_NAME}.onnx /opt/deft/models/
# Configuration is by DEFT_* environment variables (every `deft serve` flag has one; see
# `deft serve --help`). DEFT_ADDR is where `deft healthcheck` (the HEALTHCHECK) asks: keep its port
# equal to DEFT_LISTEN's.
ENV PATH=/opt/deft/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    ORT_DYLIB_PATH=/opt/deft/lib/libonnxruntime.so.${ORT_VERSION} \
    DEFT_MODEL=/opt/deft/models/${MODEL_NAME}.json \
    DEFT_LISTEN=0.0.0.0:50051 \
    DEFT_METRICS_LISTEN=0.0.0.0:9090 \
    DEFT_ADDR=127.0.0.1:50051 \
    DEFT_LOG_JSON=true \
    DEFT_DRAIN_SECONDS=20
USER 10001:10001
WORKDIR /opt/deft
# 50051: gRPC (deft.v1.Planner, grpc.health.v1.Health, reflection); 9090: Prometheus GET /metrics.
EXPOSE 50051/tcp 9090/tcp
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
    CMD ["/opt/deft/bin/deft", "healthcheck", "--timeout", "3s"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["/opt/deft/bin/deft"]
CMD ["serve"]
