# syntax=docker/dockerfile:1
# The project's image, built from this repository. Build context: the repository root
#   docker build -f docker/Dockerfile -t teleop-wave .                              # everything
#   docker build -f docker/Dockerfile --build-arg EXTRAS=vehicle -t teleop-car .    # the car
# EXTRAS names the pyproject.toml extras installed: the default (station,vehicle,bench) has every
# entry point (teleop-station, vehicle-agent, teleop-demo, teleop-bench); "vehicle" is the slim
# car image, with no FastAPI, viser or matplotlib. docker/compose.yaml builds both.
# Runs as the unprivileged user "teleop" (uid 10001).

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# --- build: a venv with the dependencies (cached until pyproject.toml changes), then the project
FROM ${PYTHON_IMAGE} AS build
ARG EXTRAS=station,vehicle,bench
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
# evdev (the G29) is built from source: a C compiler and the kernel's input headers
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev linux-libc-dev \
    && rm -rf /var/lib/apt/lists/*
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
# docker/constraints.txt pins every package of the images (`make lock` writes it from
# pyproject.toml), so two builds of one commit install the same versions
COPY pyproject.toml docker/constraints.txt ./
# the dependency layer: pyproject.toml's [project] dependencies and those of the EXTRAS (an
# extra's reference to the project's own extras is left out: its extras are listed too), not
# the project itself
RUN python -c "import os, tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
deps = list(p['dependencies']); extras = [e for e in os.environ['EXTRAS'].split(',') if e]; \
deps += [d for e in extras for d in p['optional-dependencies'][e] if not d.startswith(p['name'])]; \
print('\n'.join(deps))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt -c constraints.txt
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
