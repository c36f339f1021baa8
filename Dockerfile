# cutpose image: build stage, then a slim Debian runtime with the ONNX Runtime library from
# the same `onnxruntime` wheel scripts/setup installs, a non-root user, the demo model
# repository baked in at /models (mount your own over it), `cutpose serve` as the default.
#   docker build -t cutpose:0.1.0 .
#   docker run --rm -p 8080:8080 -p 50051:50051 cutpose:0.1.0
# scripts/build-image assembles the same image without a daemon (debootstrap + umoci).
# GPU: build with --build-arg ORT_WHEEL=onnxruntime-gpu (and run on an NVIDIA runtime with
# --provider cuda); the CUDA libraries it needs are not in this image (docs/deploy.md).

ARG ORT_VERSION=1.31.1
ARG ORT_WHEEL=onnxruntime

FROM rust:1.95-slim-trixie AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin cutpose

FROM python:3.11-slim-trixie AS ort
ARG ORT_VERSION
ARG ORT_WHEEL
RUN pip download --no-deps --only-binary=:all: --dest /wheel "${ORT_WHEEL}==${ORT_VERSION}" \
 && python -m zipfile -e /wheel/*.whl /unpacked \
 && mkdir -p /opt/onnxruntime/lib \
 && cp /unpacked/onnxruntime/capi/libonnxruntime*.so* /opt/onnxruntime/lib/

FROM debian:trixie-slim AS runtime
ARG ORT_VERSION
RUN groupadd --system --gid 10001 cutpose \
 && useradd --system --uid 10001 --gid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin cutpose
COPY --from=ort /opt/onnxruntime /opt/onnxruntime
COPY --from=build /src/target/release/cutpose /usr/local/bin/cutpose
COPY models/manifest.toml /models/manifest.toml
COPY models/planted /models/planted
COPY models/tiny /models/tiny
COPY models/classifier /models/classifier
COPY examples/frame /examples/frame
ENV CUTPOSE_ORT_LIB=/opt/onnxruntime/lib/libonnxruntime.so.${ORT_VERSION} \
    CUTPOSE_MODELS=/models \
    CUTPOSE_HTTP=0.0.0.0:8080 \
    CUTPOSE_GRPC=0.0.0.0:50051
USER 10001:10001
EXPOSE 8080 50051
ENTRYPOINT ["/usr/local/bin/cutpose"]
CMD ["serve"]
