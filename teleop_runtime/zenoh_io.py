"""Zenoh plumbing: the one function that builds ``zenoh.Config``, and the control QoS."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import zenoh


def zenoh_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: Path | None = None,
) -> zenoh.Config:
    """A ``zenoh.Config`` for ``mode`` (``peer`` or ``client``) with explicit endpoints.

    Multicast scouting is off unless asked for: peers find each other through ``listen`` /
    ``connect`` (loopback in tests, the car's address in the field). Empty ``listen`` keeps
    zenoh's default listener only with multicast scouting or a config file (which may set its
    own); otherwise a peer listens on a random loopback port.

    ``config_file`` (a zenoh JSON5 config) is the base the settings above are written over: it
    carries what the settings do not, e.g. TLS certificates and user/password login
    (``docker/compose.tls.yaml``).
    """
    if mode not in ("peer", "client"):
        raise ValueError(f"require mode peer or client, got {mode!r}")
    conf = zenoh.Config.from_file(str(config_file)) if config_file is not None else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    elif mode == "peer" and config_file is None and not multicast_scouting:
        # zenoh's default peer listener is every interface on a random port, which exposes the
        # process to the network; loopback keeps what it is for here (peers on this machine
        # that learn of it through gossip connect to it directly)
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def declare_control_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for control traffic: express (no batching), real-time priority, and dropped
    rather than queued on congestion (a late control sample is worse than a lost one)."""
    return session.declare_publisher(
        key,
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.DROP,
    )


def declare_telemetry_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for status and telemetry: default data priority, below control traffic."""
    return session.declare_publisher(
        key, priority=zenoh.Priority.DATA, congestion_control=zenoh.CongestionControl.DROP
    )


def declare_video_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for camera frames: the lowest data priority (below status and far below
    control, so zenoh sends control samples first), batched (not express), and dropped on
    congestion: a frame that cannot go now is worth nothing later."""
    return session.declare_publisher(
        key,
        priority=zenoh.Priority.DATA_LOW,
        congestion_control=zenoh.CongestionControl.DROP,
        express=False,
    )
