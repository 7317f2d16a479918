# bridgeseg service image.
#   docker build -t bridgeseg .
#   docker run -p 8080:8080 -v bridgeseg-data:/data -e BRIDGESEG_API_KEYS=change-me bridgeseg
# The service listens on 0.0.0.0 inside the container, so it refuses to start without API keys
# (set BRIDGESEG_API_KEYS, or pass --insecure for a private network).

FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin bridgeseg

# ONNX Runtime for the optional SegGPT segmenter, from the PyPI wheel (the version ort's
# api-31 feature expects); only the shared library is kept.
FROM python:3.11-slim-bookworm AS ort
RUN pip install --no-cache-dir onnxruntime==1.31.1 \
 && cp "$(python -c 'import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))')"/capi/libonnxruntime.so.* /libonnxruntime.so

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates curl libgomp1 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home /data bridgeseg \
 && mkdir -p /data && chown bridgeseg /data
COPY --from=build /src/target/release/bridgeseg /usr/local/bin/bridgeseg
COPY --from=ort /libonnxruntime.so /usr/local/lib/libonnxruntime.so
ENV ORT_DYLIB_PATH=/usr/local/lib/libonnxruntime.so \
    BRIDGESEG_BIND=0.0.0.0:8080 \
    BRIDGESEG_DATA_DIR=/data
USER bridgeseg
VOLUME /data
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["bridgeseg", "serve"]
