# syntax=docker/dockerfile:1
# Build: docker build -f deploy/Dockerfile -t expectd .
# Run:   docker run -p 8080:8080 -p 9090:9090 -v expectd-state:/var/lib/expectd \
#          -v $PWD/tokens.txt:/etc/expectd/tokens.txt:ro expectd
# (the server refuses a non-loopback address without a token file; see README, "Running it safely")

FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
# The whole workspace (the root package and crates/core; .dockerignore leaves out target/), with
# the registry and target cached between builds so a source edit does not rebuild dependencies.
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin expectd \
    && cp target/release/expectd /expectd && strip /expectd

FROM debian:bookworm-slim AS runtime
RUN useradd --system --uid 10001 --home-dir /var/lib/expectd --create-home expectd
COPY --from=build /expectd /usr/local/bin/expectd
USER 10001
WORKDIR /var/lib/expectd
ENV EXPECTD_ADDR=0.0.0.0:8080 \
    EXPECTD_ADMIN_ADDR=0.0.0.0:9090 \
    EXPECTD_AUTH_TOKENS=/etc/expectd/tokens.txt \
    EXPECTD_SNAPSHOT=/var/lib/expectd/state.snap \
    EXPECTD_LOG_FORMAT=json
EXPOSE 8080 9090
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/expectd", "serve"]
