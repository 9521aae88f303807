# Emulated boats and the fleet service, as on a laptop before going to sea:
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml exec fleet \
#       usvlink obstacle add --config /config/fleet.yaml --lat -35.3630 --lon 149.1660 --radius-m 5 --ttl-s 60
# On a boat, drop the emulator service, give the fleet service the autopilot
# (devices: ["/dev/ttyACM0:/dev/ttyACM0"], a serial link in the config) and a
# zenoh.listen address on the boats' network.
name: usvlink

x-config: &config
  type: bind
  source: ../configs/fleet.yaml
  target: /config/fleet.yaml
  read_only: true

services:
  emulator:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: usvlink:latest
    command: ["emulate", "--config", "/config/fleet.yaml", "--out", "/runs/emulator"]
    volumes:
      - *config
      - runs:/runs
    healthcheck:
      # the image's healthcheck watches the fleet service's status file; the emulator writes none
      disable: true
    restart: unless-stopped

  fleet:
    image: usvlink:latest
    depends_on:
      emulator:
        condition: service_started
    # share the emulator's network namespace: the shipped config's udpout:127.0.0.1 links reach it
    network_mode: "service:emulator"
    command: ["fleet", "--config", "/config/fleet.yaml", "--out", "/runs/fleet"]
    volumes:
      - *config
      - runs:/runs
    environment:
      USVLINK_STATUS_FILE: /tmp/usvlink-status.json
    healthcheck:
      test: ["CMD", "python", "-m", "usvlink.health", "--max-age-s", "5"]
      interval: 10s
      timeout: 5s
      start_period: 60s
      retries: 3
    stop_signal: SIGTERM
    stop_grace_period: 10s
    restart: unless-stopped

volumes:
  runs: {}
