#!/usr/bin/env bash
# Test-only PKI and credentials for the TLS overlay (docker/compose.tls.yaml).
#
#   docker/gen-test-certs.sh [OUT_DIR]      # default: docker/certs (git-ignored by convention)
#
# Writes into OUT_DIR:
#   ca.pem, ca-key.pem            a throw-away certificate authority (10 days)
#   router.pem, router-key.pem    the router's certificate, SAN DNS:zenoh, DNS:localhost,
#                                 IP:127.0.0.1 (+ $ROUTER_SANS), signed by the CA
#   credentials.txt               the router's user/password dictionary (user:password lines)
#   station.json5, vehicle.json5  the apps' zenoh base configs: trust ca.pem, log in with their
#                                 own user and a random password (STATION_/VEHICLE_ZENOH_CONFIG_FILE)
#
# Files are world-readable so the containers' non-root users can read them: these are test
# credentials for a demo, not a deployment's (see docs/docker.md).
set -euo pipefail

out=${1:-"$(cd "$(dirname "$0")" && pwd)/certs"}
days=${CERT_DAYS:-10}
# extra names for the router certificate, e.g. ROUTER_SANS=DNS:router.lan,IP:192.168.1.10
sans="DNS:zenoh,DNS:localhost,IP:127.0.0.1${ROUTER_SANS:+,$ROUTER_SANS}"
mkdir -p "$out"
cd "$out"

openssl req -x509 -newkey rsa:2048 -nodes -days "$days" -sha256 \
    -keyout ca-key.pem -out ca.pem -subj "/CN=teleop test CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null

openssl req -newkey rsa:2048 -nodes -sha256 -keyout router-key.pem -out router.csr \
    -subj "/CN=zenoh" 2>/dev/null
cat > router.ext <<EXT
basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth
subjectAltName=$sans
EXT
openssl x509 -req -in router.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
    -days "$days" -sha256 -extfile router.ext -out router.pem 2>/dev/null
rm -f router.csr router.ext ca.srl

password() { openssl rand -hex 16; }
station_pw=$(password)
vehicle_pw=$(password)
printf 'station:%s\nvehicle:%s\n' "$station_pw" "$vehicle_pw" > credentials.txt

client_config() { # user password
    cat <<JSON
{
  transport: {
    link: { tls: { root_ca_certificate: "/certs/ca.pem" } },
    auth: { usrpwd: { user: "$1", password: "$2" } },
  },
}
JSON
}
client_config station "$station_pw" > station.json5
client_config vehicle "$vehicle_pw" > vehicle.json5

chmod 0644 ./*.pem credentials.txt station.json5 vehicle.json5
chmod 0600 ca-key.pem
echo "test certificates and credentials in $out"
