"""Whether a zenoh configuration exposes the control link beyond this machine unauthenticated.

Plain zenoh authenticates nobody: any peer that reaches a listener (or a router the process
connects to) can publish the car's command key. So both processes refuse a configuration in
which an endpoint they listen on or connect to is not loopback, unless that endpoint is TLS
(``tls/`` or ``quic/``) with mutual authentication: ``enable_mtls``, a root CA, and this side's
own certificate and key for the direction (``listen_*`` for a listener, ``connect_*`` for a
connection). ``--insecure-link`` overrides the refusal (the process then says so at start and
in its status). Multicast scouting counts as exposure too: it announces the process to the LAN.

:func:`link_refusal` reads the final ``zenoh.Config`` (after the config file and the settings
are merged), so what is checked is what zenoh will use.
"""

from __future__ import annotations

import ipaddress
import json
from typing import Any

import zenoh

from teleop_runtime.settings import ZenohSettings

SECURE_PROTOCOLS = frozenset({"tls", "quic"})

HOW_TO_FIX = (
    "use TLS with client certificates (teleop-certs OUT_DIR --vehicle-id ID writes the "
    "certificates and a zenoh config for each side; pass it with --zenoh-config), bind to "
    "127.0.0.1, or accept an unauthenticated link with --insecure-link (docs/security.md)"
)

INSECURE_WARNING = (
    "--insecure-link: the zenoh link is not authenticated; anyone who reaches its endpoints "
    "can send the car commands (docs/security.md)"
)


def _get(conf: zenoh.Config, key: str) -> Any:
    return json.loads(conf.get_json(key))


def endpoint_host(endpoint: str) -> str:
    """``tcp/[::1]:7447#iface=lo`` -> ``::1``; ``tls/car0.lan:7447`` -> ``car0.lan``."""
    addr = endpoint.partition("/")[2].split("#", 1)[0].split("?", 1)[0]
    if addr.startswith("["):
        return addr[1 : addr.find("]")]
    host, sep, _ = addr.rpartition(":")
    return host if sep else addr


def is_loopback_endpoint(endpoint: str) -> bool:
    host = endpoint_host(endpoint).lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _endpoints(conf: zenoh.Config, key: str, mode: str) -> list[str]:
    value = _get(conf, key)
    if isinstance(value, dict):  # a mode-dependent default: {"router": [...], "peer": [...]}
        value = value.get(mode, [])
    return [str(e) for e in value or []]


def link_refusal(conf: zenoh.Config) -> str | None:
    """Why ``conf`` would expose the link unauthenticated (naming the endpoint), or None."""
    mode = str(_get(conf, "mode") or "peer")
    tls = _get(conf, "transport/link/tls") or {}
    mtls = bool(tls.get("enable_mtls")) and bool(tls.get("root_ca_certificate"))
    own = {
        "listen": bool(tls.get("listen_certificate")) and bool(tls.get("listen_private_key")),
        "connect": bool(tls.get("connect_certificate")) and bool(tls.get("connect_private_key")),
    }
    problems = []
    for direction in ("listen", "connect"):
        for e in _endpoints(conf, f"{direction}/endpoints", mode):
            if is_loopback_endpoint(e):
                continue
            proto = e.partition("/")[0].lower()
            if proto not in SECURE_PROTOCOLS:
                problems.append(f"{direction} endpoint {e} is not loopback and not TLS")
            elif not mtls:
                problems.append(
                    f"{direction} endpoint {e}: TLS without mutual authentication "
                    "(transport/link/tls needs enable_mtls and root_ca_certificate)"
                )
            elif not own[direction]:
                problems.append(
                    f"{direction} endpoint {e}: no {direction}_certificate and "
                    f"{direction}_private_key for this side"
                )
    if _get(conf, "scouting/multicast/enabled") and not mtls:
        problems.append("multicast scouting announces this process on the network without TLS")
    if not problems:
        return None
    return "; ".join(problems) + ": " + HOW_TO_FIX


def certificate_name(settings: ZenohSettings) -> str:
    """The common name of the certificate this side presents on its zenoh link (its
    ``--zenoh-config``'s ``connect_certificate``, else ``listen_certificate``), ``""`` without
    one or when it cannot be read."""
    if settings.zenoh_config_file is None:
        return ""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        conf = zenoh.Config.from_file(str(settings.zenoh_config_file))
        tls = _get(conf, "transport/link/tls") or {}
        path = tls.get("connect_certificate") or tls.get("listen_certificate")
        if not path:
            return ""
        with open(path, "rb") as f:
            cert = x509.load_pem_x509_certificate(f.read())
        names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        return str(names[0].value) if names else ""
    except (OSError, ValueError, zenoh.ZError):
        return ""
