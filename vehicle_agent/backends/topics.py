"""ROS 2 topic names, checked without importing the ROS 2 backend's libraries (the settings
validate them on every backend)."""

from __future__ import annotations


def validate_topic(name: str) -> str:
    """A fully qualified ROS 2 topic name (``/drive``, ``/car0/odom``); raises ValueError."""
    if not name.startswith("/") or name.endswith("/") or len(name) < 2:
        raise ValueError(f"require a topic like /drive, got {name!r}")
    for token in name.split("/")[1:]:
        ok = bool(token) and (token[0].isalpha() or token[0] == "_")
        if not ok or not all(c.isascii() and (c.isalnum() or c == "_") for c in token):
            raise ValueError(f"require a topic of [A-Za-z0-9_] tokens like /drive, got {name!r}")
    return name
