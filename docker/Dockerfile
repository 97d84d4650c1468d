# syntax=docker/dockerfile:1
#
# The motorlab daemon for a bench PC with an NI PCI-6229 (Comedi).
#
# Build from the repository root (the context is the whole workspace):
#
#   docker build -f docker/Dockerfile \
#       --build-arg IOCARD_GID="$(getent group iocard | cut -d: -f3)" -t motorlab .
#
# or `docker compose -f docker/compose.yaml up -d --build` (docker/compose.yaml).
# The ignore file is docker/Dockerfile.dockerignore: BuildKit reads
# <Dockerfile>.dockerignore next to the Dockerfile before a .dockerignore at the
# context root.

# ---- 1. The binary, with the Comedi card (links libcomedi). ----
# The same glibc as the runtime stage (bookworm); Rust at or above the workspace's
# rust-version (1.85), pinned to the toolchain the project is tested with.
FROM rust:1.95.0-bookworm AS build
# DL3008 (apt versions unpinned), here and in the runtime stage: bookworm is a
# stable release whose archive keeps only the current version of each package,
# so an exact pin breaks the build at the package's next security update. The
# base image tags are pinned instead.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libcomedi-dev pkg-config \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY crates/ crates/
# The dashboard bundle is committed (web/dist, embedded by crates/server): no Node
# stage, and the image embeds exactly the page the tests checked.
COPY web/dist/ web/dist/
# The target dir and the registry are BuildKit caches (a rebuild after a source
# change does not start from zero); the binary is copied out of the cache in the
# same step.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p motorlab --features comedi \
    && install -D -m 0755 target/release/motorlab /out/motorlab

# ---- 2. The runtime image. ----
FROM debian:bookworm-slim
# libcomedi0: the card's library (and the udev rule, unused in a container).
# ca-certificates: webhooks over https. curl: the health check.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libcomedi0 ca-certificates curl \
    && rm -rf /var/lib/apt/lists/*

# /dev/comedi0 on the host is mode 0660, group iocard; a device passed into a
# container keeps its numeric owner, so the image's iocard must have the host's
# GID (`getent group iocard | cut -d: -f3`). It differs between machines
# (libcomedi0 creates it as a dynamic system group), so there is no default;
# --non-unique: it may equal a GID the base image already uses.
# docker/compose.yaml also adds the same GID at run time (group_add).
ARG IOCARD_GID
# The daemon's user: not root, member of iocard. Real-time scheduling and
# mlockall come from the container's rtprio and memlock limits (compose.yaml).
# A fixed UID/GID (10001), so that a bind-mounted data directory can be chowned
# to it on the host.
RUN if [ -z "${IOCARD_GID}" ]; then \
        echo "IOCARD_GID is not set: build with --build-arg IOCARD_GID=\"\$(getent group iocard | cut -d: -f3)\" (the GID that owns /dev/comedi0 on the host)" >&2; \
        exit 1; \
    fi \
    && groupadd --system --non-unique --gid "${IOCARD_GID}" iocard \
    && groupadd --system --gid 10001 motorlab \
    && useradd --system --uid 10001 --gid motorlab --groups iocard --home-dir /var/lib/motorlab \
        --no-create-home --shell /usr/sbin/nologin motorlab \
    && install -d -o motorlab -g motorlab -m 0750 /var/lib/motorlab \
    && install -d -m 0755 /etc/motorlab

COPY --from=build /out/motorlab /usr/local/bin/motorlab
# The default configuration: the PCI-6229 bench listening on 0.0.0.0:8080, which
# needs a token (MOTORLAB_TOKEN). docker/compose.yaml mounts the same file
# read-only over it, so that it can be edited without a rebuild.
COPY docker/motorlab.toml /etc/motorlab/motorlab.toml

# By UID, which the host resolves too; the supplementary group iocard still comes
# from the image's /etc/group.
USER 10001
WORKDIR /var/lib/motorlab
# The SQLite recording and the webhook outbox: keep them across containers.
VOLUME ["/var/lib/motorlab"]
EXPOSE 8080
# SIGTERM stops the daemon cleanly: the experiment is stopped, the output goes to
# 0 V, the recording is flushed.
STOPSIGNAL SIGTERM
# 200 while the real-time loop runs, 503 once it has stopped (deadman, card error,
# over-speed trip); curl -f turns the 503 into a failure.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8080/api/health"]
ENTRYPOINT ["/usr/local/bin/motorlab"]
CMD ["run", "--config", "/etc/motorlab/motorlab.toml"]
