"""``teleop-certs OUT_DIR --vehicle-id car0 [--vehicle-id car1 ...]``: pair a station with cars.

Writes into ``OUT_DIR`` (which must not hold any of these files yet: keys are never overwritten):

* ``ca.pem``, ``ca-key.pem``: a private certificate authority for this pairing. Keep the key
  off the cars (it signs new members); the certificate goes everywhere.
* ``station.pem``, ``station-key.pem``: common name ``station``.
* ``vehicle-<id>.pem``, ``vehicle-<id>-key.pem`` per car: common name ``vehicle-<id>``.
* ``station.json5``, ``vehicle-<id>.json5``: zenoh configs (``--zenoh-config``) that use TLS only,
  with mutual authentication (each side presents its certificate, signed by the CA), and
  zenoh access control keyed on the certificates' common names:

  - a car accepts ``put`` on ``teleop/<id>/command``, ``config``, ``faults`` only from
    ``station``, and sends its ``feedback``, ``status`` and ``video`` only to ``station``;
  - the station accepts ``put`` on ``teleop/<id>/feedback``, ``status`` and ``video`` only from
    ``vehicle-<id>``, and sends commands, config and faults for ``<id>`` only to it;
  - declarations, queries (clock sync), replies and liveliness under ``teleop/<id>/`` pass
    between the station and that car; everything else is denied.

Keys are ECDSA P-256, certificates valid for ``--days`` (default 825). Every certificate names
``localhost`` and ``127.0.0.1`` (for a pair on one machine) and the ``--san`` names given;
name verification on connect is off since the peer's identity is its common name, checked by
access control against a CA that signs only this pairing's members.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from teleop_core.keys import validate_vehicle_id

STATION_CN = "station"
VEHICLE_PORT = 7447
ALL_MESSAGES_BUT_PUT = [
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]
TO_VEHICLE = ("command", "config", "faults", "control")
FROM_VEHICLE = ("feedback", "status", "video")


def vehicle_cn(vehicle_id: str) -> str:
    return f"vehicle-{vehicle_id}"


@dataclass(frozen=True)
class Identity:
    cert: x509.Certificate
    key: ec.EllipticCurvePrivateKey


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def make_ca(days: int, now: dt.datetime) -> Identity:
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name("teleop pairing CA")
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return Identity(cert, key)


def make_member(
    ca: Identity, cn: str, sans: Sequence[str], days: int, now: dt.datetime
) -> Identity:
    """A certificate for ``cn`` signed by ``ca``, usable as TLS server and client."""
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = [x509.DNSName(cn), x509.DNSName("localhost")]
    names.append(x509.IPAddress(ipaddress.ip_address("127.0.0.1")))
    for san in sans:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(san)))
        except ValueError:
            names.append(x509.DNSName(san))
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca.cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca.key.public_key()),
            critical=False,
        )
        .sign(ca.key, hashes.SHA256())
    )
    return Identity(cert, key)


def _tls(ca_path: Path, cert: Path, key: Path) -> dict[str, Any]:
    return {
        "root_ca_certificate": str(ca_path),
        "listen_certificate": str(cert),
        "listen_private_key": str(key),
        "connect_certificate": str(cert),
        "connect_private_key": str(key),
        "enable_mtls": True,
        "verify_name_on_connect": False,
    }


def _keys(vehicle_id: str, leaves: Sequence[str]) -> list[str]:
    return [f"teleop/{vehicle_id}/{leaf}" for leaf in leaves]


def vehicle_config(vehicle_id: str, ca: Path, cert: Path, key: Path) -> dict[str, Any]:
    """The car's zenoh config: listens on TLS, accepts control only from the station."""
    return {
        "mode": "peer",
        "listen": {"endpoints": [f"tls/0.0.0.0:{VEHICLE_PORT}"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": _tls(ca, cert, key)}},
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": [
                {
                    "id": "control from the station",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "key_exprs": _keys(vehicle_id, TO_VEHICLE),
                },
                {
                    "id": "feedback to the station",
                    "permission": "allow",
                    "flows": ["egress"],
                    "messages": ["put"],
                    "key_exprs": _keys(vehicle_id, FROM_VEHICLE),
                },
                {
                    "id": "declarations, clock sync and liveliness",
                    "permission": "allow",
                    "flows": ["ingress", "egress"],
                    "messages": ALL_MESSAGES_BUT_PUT,
                    "key_exprs": [f"teleop/{vehicle_id}/**"],
                },
            ],
            "subjects": [{"id": STATION_CN, "cert_common_names": [STATION_CN]}],
            "policies": [
                {
                    "id": "the station drives this car",
                    "rules": [
                        "control from the station",
                        "feedback to the station",
                        "declarations, clock sync and liveliness",
                    ],
                    "subjects": [STATION_CN],
                }
            ],
        },
    }


def station_config(vehicle_ids: Sequence[str], ca: Path, cert: Path, key: Path) -> dict[str, Any]:
    """The station's zenoh config: connects over TLS (``--connect tls/<car>:7447``), listens
    nowhere, and takes each car's feedback only from that car's certificate."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for vid in vehicle_ids:
        cn = vehicle_cn(vid)
        ids = [f"control to {cn}", f"feedback from {cn}", f"declarations with {cn}"]
        rules += [
            {
                "id": ids[0],
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["put"],
                "key_exprs": _keys(vid, TO_VEHICLE),
            },
            {
                "id": ids[1],
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": _keys(vid, FROM_VEHICLE),
            },
            {
                "id": ids[2],
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": ALL_MESSAGES_BUT_PUT,
                "key_exprs": [f"teleop/{vid}/**"],
            },
        ]
        subjects.append({"id": cn, "cert_common_names": [cn]})
        policies.append({"id": f"{cn} is driven from here", "rules": ids, "subjects": [cn]})
    return {
        "mode": "peer",
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": _tls(ca, cert, key)}},
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        },
    }


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _write(path: Path, data: bytes, private: bool) -> None:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    fd = os.open(path, flags, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def outputs(vehicle_ids: Sequence[str]) -> list[str]:
    names = ["ca.pem", "ca-key.pem", "station.pem", "station-key.pem", "station.json5"]
    for vid in vehicle_ids:
        cn = vehicle_cn(vid)
        names += [f"{cn}.pem", f"{cn}-key.pem", f"{cn}.json5"]
    return names


def generate(
    out_dir: Path,
    vehicle_ids: Sequence[str],
    sans: Sequence[str] = (),
    days: int = 825,
    config_dir: Path | None = None,
) -> list[Path]:
    """Write everything (module docstring); the configs name the files under ``config_dir``
    (default: ``out_dir``, absolute). Raises FileExistsError before writing anything if one of
    the files exists, ValueError for a bad vehicle id, a repeated one or ``days < 1``."""
    if not vehicle_ids:
        raise ValueError("vehicle_id: require at least one --vehicle-id")
    ids = [validate_vehicle_id(v) for v in vehicle_ids]
    if len(set(ids)) != len(ids):
        raise ValueError("vehicle_id: each --vehicle-id once")
    if days < 1:
        raise ValueError("days: require days >= 1")
    out_dir.mkdir(parents=True, exist_ok=True)
    existing = [n for n in outputs(ids) if (out_dir / n).exists()]
    if existing:
        raise FileExistsError(f"{out_dir} already holds {', '.join(existing)}: not overwritten")
    base = config_dir if config_dir is not None else out_dir.resolve()
    now = dt.datetime.now(dt.UTC)
    ca = make_ca(days, now)
    written: list[Path] = []

    def put(name: str, data: bytes, private: bool = False) -> None:
        _write(out_dir / name, data, private)
        written.append(out_dir / name)

    pem = serialization.Encoding.PEM
    put("ca.pem", ca.cert.public_bytes(pem))
    put("ca-key.pem", _pem_key(ca.key), private=True)
    members = [(STATION_CN, None), *((vehicle_cn(v), v) for v in ids)]
    for cn, vid in members:
        member = make_member(ca, cn, sans, days, now)
        put(f"{cn}.pem", member.cert.public_bytes(pem))
        put(f"{cn}-key.pem", _pem_key(member.key), private=True)
        paths = (base / "ca.pem", base / f"{cn}.pem", base / f"{cn}-key.pem")
        conf = station_config(ids, *paths) if vid is None else vehicle_config(vid, *paths)
        put(f"{cn}.json5", (json.dumps(conf, indent=2) + "\n").encode())
    return written


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop-certs", description=__doc__.split("\n\n")[0].split(": ", 1)[1]
    )
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p.add_argument("--vehicle-id", action="append", dest="vehicle_ids", default=[], required=True)
    p.add_argument(
        "--san",
        action="append",
        default=[],
        help="an extra DNS name or IP address for every certificate (repeatable)",
    )
    p.add_argument("--days", type=int, default=825, help="validity, days (default 825)")
    p.add_argument(
        "--config-dir",
        type=Path,
        help="the directory the configs name the files in, if it differs on the machines "
        "(e.g. /etc/teleop/certs); default OUT_DIR",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        written = generate(args.out_dir, args.vehicle_ids, args.san, args.days, args.config_dir)
    except (ValueError, FileExistsError) as exc:
        print(f"teleop-certs: {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
