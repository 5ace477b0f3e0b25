# Overlay: TLS and user/password login between the apps and the router.
#
#   docker/gen-test-certs.sh                  # test CA, router certificate, credentials -> docker/certs
#   docker compose -f docker/compose.yaml -f docker/compose.tls.yaml up --build
#
# The router listens on tls/0.0.0.0:7447 only (zenoh-router-tls.json5), with a certificate for
# "zenoh" and "localhost", and admits the users in certs/credentials.txt. Each app connects to
# tls/zenoh:7447 with a base zenoh config (STATION_/VEHICLE_ZENOH_CONFIG_FILE) that trusts the
# test CA and carries its own user and password.
services:
  zenoh:
    command: ["-c", "/etc/zenoh/zenoh-router-tls.json5"]
    volumes:
      - ./zenoh-router-tls.json5:/etc/zenoh/zenoh-router-tls.json5:ro
      - ./certs:/certs:ro

  vehicle:
    environment:
      VEHICLE_CONNECT: tls/zenoh:7447
      VEHICLE_ZENOH_CONFIG_FILE: /certs/vehicle.json5
    volumes:
      - ./certs/vehicle.json5:/certs/vehicle.json5:ro
      - ./certs/ca.pem:/certs/ca.pem:ro

  vehicle-2:
    environment:
      VEHICLE_CONNECT: tls/zenoh:7447
      VEHICLE_ZENOH_CONFIG_FILE: /certs/vehicle.json5
    volumes:
      - ./certs/vehicle.json5:/certs/vehicle.json5:ro
      - ./certs/ca.pem:/certs/ca.pem:ro

  station:
    environment:
      STATION_CONNECT: tls/zenoh:7447
      STATION_ZENOH_CONFIG_FILE: /certs/station.json5
    volumes:
      - ./certs/station.json5:/certs/station.json5:ro
      - ./certs/ca.pem:/certs/ca.pem:ro

  station-2:
    environment:
      STATION_CONNECT: tls/zenoh:7447
      STATION_ZENOH_CONFIG_FILE: /certs/station.json5
    volumes:
      - ./certs/station.json5:/certs/station.json5:ro
      - ./certs/ca.pem:/certs/ca.pem:ro

  station-g29:
    environment:
      STATION_CONNECT: tls/zenoh:7447
      STATION_ZENOH_CONFIG_FILE: /certs/station.json5
    volumes:
      - ./certs/station.json5:/certs/station.json5:ro
      - ./certs/ca.pem:/certs/ca.pem:ro
