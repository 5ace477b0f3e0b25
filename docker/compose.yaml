# The demo: a zenoh router, two simulated cars (car0, car1) and two stations, all in client mode
# through the router (the shape of a deployment: cars and stations meet at routers). Station 1
# drives car0, station 2 car1; each lists both cars in its fleet table and can observe the
# other's car, ask for it, or switch to a free one (docs/station.md, "Many cars, many stations").
#
#   docker compose -f docker/compose.yaml up --build
#   station 1  http://127.0.0.1:8000/  (live view http://127.0.0.1:8080/)
#   station 2  http://127.0.0.1:8001/  (live view http://127.0.0.1:8081/)
#
# With a G29 on this machine, instead of the browser-input station (see docs/docker.md):
#   INPUT_GID=$(getent group input | cut -d: -f3) \
#     docker compose -f docker/compose.yaml --profile g29 up --build zenoh vehicle station-g29
# TLS and user/password between the apps and the router: docker/compose.tls.yaml.
# Compose names the project after this directory ("docker"); `-p teleop` renames it.

x-app: &app
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: teleop-wave:local
  restart: unless-stopped
  init: true
  stop_grace_period: 10s
  # the control loops ask for SCHED_FIFO (loop_priority); without this capability they run at
  # normal priority and log a warning (docs/performance.md)
  cap_add: [SYS_NICE]

x-station-env: &station-env
  # in a container the station must bind 0.0.0.0 to be reachable through the published port;
  # off loopback it requires a token (the API drives a car), and there is no default one:
  #   STATION_TOKEN=$(openssl rand -hex 16) docker compose -f docker/compose.yaml up --build
  STATION_HOST: 0.0.0.0
  STATION_PORT: "8000"
  STATION_VISER_PORT: "8080"
  STATION_TOKEN: ${STATION_TOKEN:?set STATION_TOKEN to a secret of 8 characters or more}
  STATION_MODE: client
  STATION_CONNECT: tcp/zenoh:7447
  # the router is reached over compose's private network by its service name, which is not
  # loopback: accepted without mutual TLS on purpose (docs/security.md; real cars pair with
  # teleop-certs instead)
  STATION_INSECURE_LINK: "true"
  STATION_VEHICLE_ID: ${VEHICLE_ID:-car0}
  STATION_STATION_NAME: station-1
  STATION_RECORD_DIR: /data/recordings

x-vehicle-health: &vehicle-health
  # the agent's liveliness token, seen through the router
  test: ["CMD", "python", "/opt/teleop/healthcheck.py", "vehicle"]
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 10s

x-station-health: &station-health
  test: ["CMD", "python", "/opt/teleop/healthcheck.py", "station"]
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 20s

services:
  zenoh:
    # the router, pinned to the minor version of the eclipse-zenoh Python dependency
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/zenoh-router.json5"]
    restart: unless-stopped
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/zenoh-router.json5:ro
    environment:
      RUST_LOG: ${ZENOH_LOG:-info}
    ports:
      # where real cars and other stations join (tcp/<this host>:7447); loopback unless asked
      - "${ZENOH_PUBLISH:-127.0.0.1}:7447:7447"
    healthcheck:
      # the REST plugin (bound to the container's loopback in the config) answers the admin
      # space once the router runs; busybox wget is in the image
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 5s

  vehicle:
    <<: *app
    # the slim car image: the vehicle extra only (no FastAPI, viser or matplotlib)
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        EXTRAS: vehicle
    image: teleop-wave-car:local
    command: ["vehicle-agent", "--backend", "sim"]
    environment:
      VEHICLE_MODE: client
      VEHICLE_CONNECT: tcp/zenoh:7447
      VEHICLE_VEHICLE_ID: ${VEHICLE_ID:-car0}
      VEHICLE_INSECURE_LINK: "true"  # compose's private network, as for the station
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck: *vehicle-health

  # the second simulated car, its own process through the same router
  vehicle-2:
    <<: *app
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        EXTRAS: vehicle
    image: teleop-wave-car:local
    command: ["vehicle-agent", "--backend", "sim"]
    environment:
      VEHICLE_MODE: client
      VEHICLE_CONNECT: tcp/zenoh:7447
      VEHICLE_VEHICLE_ID: ${SECOND_VEHICLE_ID:-car1}
      VEHICLE_INSECURE_LINK: "true"
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck: *vehicle-health

  station:
    <<: *app
    command: ["teleop-station"]
    environment:
      <<: *station-env
      STATION_INPUT: browser
    ports:
      - "${STATION_PUBLISH:-127.0.0.1}:8000:8000"
      - "${STATION_PUBLISH:-127.0.0.1}:8080:8080"
    volumes:
      - recordings:/data/recordings
    depends_on:
      zenoh:
        condition: service_healthy
      vehicle:
        condition: service_healthy
    healthcheck: *station-health

  # The second station, for the second car (and the fleet table's other row)
  station-2:
    <<: *app
    command: ["teleop-station"]
    environment:
      <<: *station-env
      STATION_INPUT: browser
      STATION_VEHICLE_ID: ${SECOND_VEHICLE_ID:-car1}
      STATION_STATION_NAME: station-2
    ports:
      - "${STATION_PUBLISH:-127.0.0.1}:8001:8000"
      - "${STATION_PUBLISH:-127.0.0.1}:8081:8080"
    volumes:
      - recordings-2:/data/recordings
    depends_on:
      zenoh:
        condition: service_healthy
      vehicle-2:
        condition: service_healthy
    healthcheck: *station-health

  # The same station reading a Logitech G29 from the host (profile g29; start it instead of
  # `station`, which publishes the same ports). /dev/input is bind-mounted, not passed as
  # devices, so a wheel unplugged and plugged back in reappears; the cgroup rule allows the input
  # character devices (major 13) and INPUT_GID is the host's `input` group.
  station-g29:
    <<: *app
    profiles: ["g29"]
    command: ["teleop-station"]
    environment:
      <<: *station-env
      STATION_INPUT: g29
    ports:
      - "${STATION_PUBLISH:-127.0.0.1}:8000:8000"
      - "${STATION_PUBLISH:-127.0.0.1}:8080:8080"
    volumes:
      - recordings:/data/recordings
      - /dev/input:/dev/input
    device_cgroup_rules:
      - "c 13:* rmw"
    group_add:
      - "${INPUT_GID:-104}"
    depends_on:
      zenoh:
        condition: service_healthy
      vehicle:
        condition: service_healthy
    healthcheck: *station-health

volumes:
  recordings:
  recordings-2:
