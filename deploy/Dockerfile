# syntax=docker/dockerfile:1
# The causalnav server image: build with the repository root as the context,
#   docker build -f deploy/Dockerfile -t causalnav .
# Stage 1 builds the release binary; stage 2 holds only that binary, run as a non-root user.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin causalnav \
 && strip target/release/causalnav

# glibc and libgcc only; uid/gid 65532 ("nonroot"), no shell.
FROM gcr.io/distroless/cc-debian12:nonroot
COPY --from=build /src/target/release/causalnav /usr/local/bin/causalnav
USER 65532:65532
# REST and gRPC (docs/design.md §5).
EXPOSE 8080 50051
# One replica keeps its SQLite file on a volume; several replicas set a postgres:// URL instead.
ENV DATABASE_URL=sqlite:/var/lib/causalnav/causalnav.db \
    CAUSALNAV_LOG_FORMAT=json
VOLUME ["/var/lib/causalnav"]
ENTRYPOINT ["/usr/local/bin/causalnav"]
CMD ["serve"]
