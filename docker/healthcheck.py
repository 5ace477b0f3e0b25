"""Container health checks (docker/compose.yaml), configured from the same environment as the
apps (``STATION_*`` / ``VEHICLE_*``). Exit 0 healthy, 1 not.

    python /opt/teleop/healthcheck.py station   # GET /api/health answers "ok"
    python /opt/teleop/healthcheck.py vehicle   # the agent's liveliness token is visible through
                                                # the router (the agent is up and connected)
"""

from __future__ import annotations

import json
import os
import sys
import urllib.request


def station() -> bool:
    port = int(os.environ.get("STATION_PORT", "8000"))
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=3) as r:
        return bool(json.load(r).get("status") == "ok")


def vehicle() -> bool:
    import zenoh

    from teleop_core.keys import vehicle_keys
    from teleop_runtime.zenoh_io import zenoh_config
    from vehicle_agent.settings import VehicleSettings

    s = VehicleSettings()
    # a client of the agent's own router (or a peer of the agent): never a listener of its own
    connect = s.connect or [e.replace("0.0.0.0", "127.0.0.1") for e in s.listen]
    conf = zenoh_config(
        "client" if s.mode == "client" else "peer", (), connect, False, s.zenoh_config_file
    )
    conf.insert_json5("listen/endpoints", "[]")
    session = zenoh.open(conf)
    try:
        replies = session.liveliness().get(vehicle_keys(s.vehicle_id).alive, timeout=3.0)
        return any(r.ok is not None for r in replies)
    finally:
        session.close()  # type: ignore[no-untyped-call]


def main(argv: list[str]) -> int:
    checks = {"station": station, "vehicle": vehicle}
    if len(argv) != 2 or argv[1] not in checks:
        print(f"usage: healthcheck.py {{{','.join(checks)}}}", file=sys.stderr)
        return 2
    try:
        ok = checks[argv[1]]()
    except Exception as e:
        print(f"{argv[1]}: unhealthy: {e}", file=sys.stderr)
        return 1
    if not ok:
        print(f"{argv[1]}: unhealthy", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
