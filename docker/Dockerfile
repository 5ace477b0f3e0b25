# syntax=docker/dockerfile:1
# One image with both entry points (teleop-station, vehicle-agent; also teleop-demo and
# teleop-bench), built from this repository. Build context: the repository root
#   docker build -f docker/Dockerfile -t teleop-wave .
# (docker/compose.yaml does this). Runs as the unprivileged user "teleop" (uid 10001).

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# --- build: a venv with the dependencies (cached until pyproject.toml changes), then the project
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
# evdev (the G29) is built from source: a C compiler and the kernel's input headers
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev linux-libc-dev \
    && rm -rf /var/lib/apt/lists/*
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
COPY pyproject.toml ./
# the dependency layer: only pyproject.toml's [project] dependencies, not the project itself
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml','rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt
COPY README.md ./
COPY teleop_core ./teleop_core
COPY teleop_runtime ./teleop_runtime
COPY station ./station
COPY vehicle_agent ./vehicle_agent
RUN pip install --no-deps . && pip check

# --- runtime: the venv, the dashboard's files, the health check; no compiler
FROM ${PYTHON_IMAGE}
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    STATION_WEB_DIR=/opt/teleop/web \
    STATION_RECORD_DIR=/data/recordings
RUN useradd --system --uid 10001 --user-group --home-dir /data --create-home teleop \
    && install -d -o teleop -g teleop /data/recordings
COPY --from=build /opt/venv /opt/venv
# the station serves web/ (station/app.py WEB_DIR is the repository's web/, which a non-editable
# install does not have): STATION_WEB_DIR points at this copy
COPY web/ /opt/teleop/web/
COPY docker/healthcheck.py /opt/teleop/healthcheck.py
USER teleop
WORKDIR /data
VOLUME ["/data/recordings"]
EXPOSE 8000 8080
CMD ["teleop-station", "--help"]
