# Multi-stage build of `firl serve`. Build from the repository root:
#   docker build -f deploy/Dockerfile -t firl .
#   docker run -p 50051:50051 -v firl-data:/var/lib/firl firl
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
# Listen on all interfaces inside the container; data in the volume.
ENV FIRL_LISTEN=0.0.0.0:50051 FIRL_DATA_DIR=/var/lib/firl/data
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/firl", "serve", "--config", "/etc/firl/firl.toml"]
