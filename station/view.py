"""The viser live view (started by the station's lifespan).

This first version serves the viser page with the link status; the plots, the 3D vehicle and the
controls are added by the live-view issue.
"""

from __future__ import annotations

import logging

import viser

from station.runtime import StationRuntime

log = logging.getLogger(__name__)


class LiveView:
    def __init__(self, runtime: StationRuntime, host: str, port: int) -> None:
        self.runtime = runtime
        self.server = viser.ViserServer(host=host, port=port, label="teleop-station", verbose=False)
        self.port = self.server.get_port()
        if port and self.port != port:
            log.warning("viser asked for port %d but bound %d", port, self.port)
        self.status = self.server.gui.add_markdown("**teleop-station** live view")

    def stop(self) -> None:
        self.server.stop()
