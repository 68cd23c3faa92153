# Build: docker build -f deploy/Dockerfile -t expectd .
# Run:   docker run -p 8080:8080 -v expectd-state:/var/lib/expectd expectd

FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
# Dependencies first, so source edits do not rebuild them.
COPY Cargo.toml Cargo.lock ./
# (Stub sources, including the bench that Cargo.toml names, so the manifest resolves.)
RUN mkdir src benches && echo 'fn main() {}' > src/main.rs && touch src/lib.rs \
    && echo 'fn main() {}' > benches/step.rs \
    && cargo build --release --locked --bin expectd || true
COPY src ./src
COPY benches ./benches
COPY models ./models
RUN touch src/main.rs src/lib.rs && cargo build --release --locked --bin expectd \
    && strip target/release/expectd

FROM debian:bookworm-slim AS runtime
RUN useradd --system --uid 10001 --home-dir /var/lib/expectd --create-home expectd
COPY --from=build /src/target/release/expectd /usr/local/bin/expectd
USER 10001
WORKDIR /var/lib/expectd
ENV EXPECTD_ADDR=0.0.0.0:8080 \
    EXPECTD_SNAPSHOT=/var/lib/expectd/state.snap \
    EXPECTD_LOG_FORMAT=json
EXPOSE 8080
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/expectd", "serve"]
