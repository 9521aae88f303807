# usvlink for companion computers (Raspberry Pi / Jetson, arm64) and laptops (amd64).
# Nothing here is arch-specific: the base image is multi-arch and every dependency
# has manylinux wheels for both, so `docker buildx build --platform linux/arm64,linux/amd64`
# works as is. Build from the repository root:
#   docker build -f docker/Dockerfile -t usvlink .

FROM python:3.11-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY usvlink ./usvlink
COPY sim ./sim
COPY configs ./configs
# a venv, so the runtime stage copies one self-contained tree and no build leftovers
RUN python -m venv /opt/usvlink \
    && /opt/usvlink/bin/pip install --no-cache-dir /src

FROM python:3.11-slim-bookworm
LABEL org.opencontainers.image.title="usvlink" \
      org.opencontainers.image.description="Formation control for ArduPilot Rover boats over MAVLink and Zenoh"
ENV PATH=/opt/usvlink/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    USVLINK_STATUS_FILE=/tmp/usvlink-status.json \
    MPLCONFIGDIR=/tmp/matplotlib
COPY --from=build /opt/usvlink /opt/usvlink
# a fixed non-root uid, so a mounted runs/ or config volume can be given to it; in dialout, so that an
# autopilot's serial device passed through (--device /dev/ttyACM0) opens for it
RUN groupadd --system --gid 10001 usvlink \
    && useradd --system --uid 10001 --gid usvlink --groups dialout --create-home --home-dir /home/usvlink usvlink \
    && mkdir -p /runs /config \
    && chown usvlink:usvlink /runs
USER 10001:10001
WORKDIR /home/usvlink
# the service rewrites its status file every control tick; stale for 5 s = unhealthy
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-m", "usvlink.health", "--max-age-s", "5"]
# Zenoh (when zenoh.listen uses this port, tls/ on a secured bus) and the default MAVLink GCS port
EXPOSE 7447/tcp 14550/udp
# SIGINT and SIGTERM both make the service put every commanded vessel in HOLD and exit
STOPSIGNAL SIGTERM
ENTRYPOINT ["usvlink"]
CMD ["fleet", "--config", "/config/fleet.yaml", "--out", "/runs/fleet"]
