"""The viser view cannot arm or reconfigure the car unless asked to (its server checks no token,
Host or Origin): by default its controls are disabled and have no effect; the e-stop works."""

from __future__ import annotations

import time

import pytest

from tests.station.live import free_port, live_station


@pytest.mark.parametrize("controls", [False, True])
def test_viser_controls_act_only_when_enabled(controls: bool) -> None:
    with live_station(viser=True, viser_port=free_port(), viser_controls=controls) as st:
        view = st.server.config.app.state.view  # type: ignore[attr-defined]
        assert view.arm.disabled is not controls
        assert view.delay.disabled is not controls
        before = st.runtime.store.current.delay_s
        # what a client's update message does on the server: the handle's value, its callbacks
        view.delay.value = 1.5
        time.sleep(0.3)
        after = st.runtime.store.current.delay_s
        assert (after == 1.5) if controls else (after == before)
        for cb in view.arm._impl.update_cb:  # a client pressing Arm runs these
            cb(None)
        assert st.runtime.controller.armed is controls
        for cb in view.estop._impl.update_cb:
            cb(None)
        assert st.runtime.controller.estopped  # the e-stop is live either way
