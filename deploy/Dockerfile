# Multi-stage build of `firl serve`, with bearer tokens required. Build from the repository root:
#   docker build -f deploy/Dockerfile -t firl .
# Make a tokens file (only hashes go in it; each token is printed once):
#   docker run --rm firl token create --role operator --label admin   # add the `line:` to ./tokens
#   docker run -p 50051:50051 -v firl-data:/var/lib/firl -v "$PWD/tokens:/etc/firl/tokens:ro" firl
# Clients then send the token: FIRL_TOKEN=firl_... firl quickstart --server http://HOST:50051
# Tokens travel in clear without TLS: mount a certificate and key and set FIRL_TLS_CERT and
# FIRL_TLS_KEY (and FIRL_TLS_CLIENT_CA for client certificates), or terminate TLS in front.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin firl

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /var/lib/firl --create-home firl
COPY --from=build /src/target/release/firl /usr/local/bin/firl
COPY deploy/firl.toml /etc/firl/firl.toml
USER firl
WORKDIR /var/lib/firl
VOLUME ["/var/lib/firl"]
EXPOSE 50051
# Listen on all interfaces inside the container; data in the volume; tokens required (the
# server does not start without the tokens file, and refuses 0.0.0.0 without tokens).
ENV FIRL_LISTEN=0.0.0.0:50051 FIRL_DATA_DIR=/var/lib/firl/data FIRL_TOKENS_FILE=/etc/firl/tokens
# grpc.health.v1 needs no token (with TLS on: `firl health --server https://localhost:50051 --ca ...`).
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["/usr/local/bin/firl", "health", "--server", "http://127.0.0.1:50051"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/firl"]
CMD ["serve", "--config", "/etc/firl/firl.toml"]
