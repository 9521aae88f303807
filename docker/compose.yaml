# The demo fleet in containers, as on companion computers: one agent per boat (`usvlink fleet
# --vessels usvN`), the emulator (its boats each on their own link) and a Zenoh router, on a secured
# bus with the certificates mounted (docker/fleet.yaml says how to make them). From the repository root:
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml run --rm cli obstacle add --config /config/fleet.yaml \
#       --lat -35.3630 --lon 149.1660 --radius-m 5 --ttl-s 60
# On the boats themselves: one agent per companion computer, its autopilot's serial device passed
# through (docs/deployment.md), or docker/usvlink@.service without Docker.
name: usvlink

x-config: &config
  type: bind
  source: ./fleet.yaml
  target: /config/fleet.yaml
  read_only: true

x-ca: &ca
  type: bind
  source: ./certs/ca.pem
  target: /certs/ca.pem
  read_only: true

x-agent: &agent
  image: usvlink:latest
  depends_on:
    emulator:
      condition: service_started
    router:
      condition: service_started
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
      # the image's healthcheck watches a fleet agent's status file; the emulator writes none
      disable: true
    restart: unless-stopped

  router:
    image: usvlink:latest
    depends_on:
      emulator:
        condition: service_started   # built by the emulator's service
    command: ["router", "--config", "/config/fleet.yaml", "--listen", "tls/0.0.0.0:7447"]
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/router.pem, target: /certs/router.pem, read_only: true}
      - {type: bind, source: ./certs/router.key, target: /certs/router.key, read_only: true}
    healthcheck:
      disable: true
    restart: unless-stopped

  agent-usv0:
    <<: *agent
    command: ["fleet", "--config", "/config/fleet.yaml", "--vessels", "usv0", "--out", "/runs/usv0"]
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/usv0.pem, target: /certs/usv0.pem, read_only: true}
      - {type: bind, source: ./certs/usv0.key, target: /certs/usv0.key, read_only: true}
      - runs:/runs

  agent-usv1:
    <<: *agent
    command: ["fleet", "--config", "/config/fleet.yaml", "--vessels", "usv1", "--out", "/runs/usv1"]
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/usv1.pem, target: /certs/usv1.pem, read_only: true}
      - {type: bind, source: ./certs/usv1.key, target: /certs/usv1.key, read_only: true}
      - runs:/runs

  agent-usv2:
    <<: *agent
    command: ["fleet", "--config", "/config/fleet.yaml", "--vessels", "usv2", "--out", "/runs/usv2"]
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/usv2.pem, target: /certs/usv2.pem, read_only: true}
      - {type: bind, source: ./certs/usv2.key, target: /certs/usv2.key, read_only: true}
      - runs:/runs

  agent-usv3:
    <<: *agent
    command: ["fleet", "--config", "/config/fleet.yaml", "--vessels", "usv3", "--out", "/runs/usv3"]
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/usv3.pem, target: /certs/usv3.pem, read_only: true}
      - {type: bind, source: ./certs/usv3.key, target: /certs/usv3.key, read_only: true}
      - runs:/runs

  agent-usv4:
    <<: *agent
    command: ["fleet", "--config", "/config/fleet.yaml", "--vessels", "usv4", "--out", "/runs/usv4"]
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/usv4.pem, target: /certs/usv4.pem, read_only: true}
      - {type: bind, source: ./certs/usv4.key, target: /certs/usv4.key, read_only: true}
      - runs:/runs

  agent-usv5:
    <<: *agent
    command: ["fleet", "--config", "/config/fleet.yaml", "--vessels", "usv5", "--out", "/runs/usv5"]
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/usv5.pem, target: /certs/usv5.pem, read_only: true}
      - {type: bind, source: ./certs/usv5.key, target: /certs/usv5.key, read_only: true}
      - runs:/runs

  cli:
    # `docker compose run --rm cli obstacle add ...`: the obstacle source "cli" and its certificate
    image: usvlink:latest
    profiles: ["tools"]
    depends_on:
      router:
        condition: service_started
    volumes:
      - *config
      - *ca
      - {type: bind, source: ./certs/cli.pem, target: /certs/cli.pem, read_only: true}
      - {type: bind, source: ./certs/cli.key, target: /certs/cli.key, read_only: true}
    healthcheck:
      disable: true

volumes:
  runs: {}
