# The motorlab daemon on a bench PC with an NI PCI-6229 at /dev/comedi0.
#
#   cd docker
#   printf 'IOCARD_GID=%s\nMOTORLAB_TOKEN=%s\n' \
#       "$(getent group iocard | cut -d: -f3)" "$(head -c 24 /dev/urandom | base64)" > .env
#   chmod 600 .env
#   docker compose up -d --build
#
# Compose reads .env next to this file; both variables are required and
# `docker compose` stops with a message naming the one that is missing. Edit
# ./motorlab.toml (mounted read-only) and `docker compose restart` to change the
# configuration. The dashboard is then on http://<bench PC>:8080.
name: motorlab

services:
  motorlab:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        IOCARD_GID: "${IOCARD_GID:?set IOCARD_GID to the GID of the host group iocard that owns /dev/comedi0 (getent group iocard | cut -d: -f3)}"
    image: motorlab:local
    devices:
      - /dev/comedi0:/dev/comedi0
    # The device node keeps the host's owner and mode (0660, group iocard): the
    # daemon's user needs the host's iocard GID, whatever the image calls it.
    group_add:
      - "${IOCARD_GID:?set IOCARD_GID to the GID of the host group iocard that owns /dev/comedi0 (getent group iocard | cut -d: -f3)}"
    environment:
      # [server] listen is 0.0.0.0:8080 in the container, which the daemon refuses
      # to serve without a token (>= 16 characters).
      MOTORLAB_TOKEN: "${MOTORLAB_TOKEN:?set MOTORLAB_TOKEN (at least 16 characters), the bearer token that guards every change through the API}"
    # SCHED_FIFO at priority 80 and mlockall for the non-root user come from these
    # two limits (the kernel allows an unprivileged thread real-time priorities up
    # to RLIMIT_RTPRIO, and locking up to RLIMIT_MEMLOCK).
    ulimits:
      rtprio: 99
      memlock: -1
    # SYS_NICE is the only capability kept: it matters when the container runs
    # as root (user: "0"); the default user relies on the limits above.
    cap_drop:
      - ALL
    cap_add:
      - SYS_NICE
    security_opt:
      - no-new-privileges:true
    read_only: true
    tmpfs:
      - /tmp
    volumes:
      - type: bind
        source: ./motorlab.toml
        target: /etc/motorlab/motorlab.toml
        read_only: true
        bind:
          # A missing file is an error, not an empty directory made in its place.
          create_host_path: false
      - type: volume
        source: motorlab-data
        target: /var/lib/motorlab
    ports:
      - "8080:8080"
    # A failed self-check (no card, wrong board, bad calibration) exits non-zero:
    # try again. A clean stop (SIGTERM) exits 0 and stays stopped.
    restart: on-failure
    stop_signal: SIGTERM
    # Time to stop an experiment, write 0 V and flush the recording before the
    # SIGKILL. After a SIGKILL the card keeps its last output: run
    # `docker compose run --rm motorlab safe-state --config /etc/motorlab/motorlab.toml`.
    stop_grace_period: 30s
    healthcheck:
      # 503 once the real-time loop has stopped (deadman, card error, over-speed).
      test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8080/api/health"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 30s

volumes:
  motorlab-data:
