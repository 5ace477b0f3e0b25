"""``vehicle-agent``: run the vehicle agent until SIGINT or SIGTERM.

Exit codes: 0 after a clean stop, 1 if the loop or the backend failed, 2 on invalid settings
(the message names the setting, as the command-line option and the environment variable).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from collections.abc import Sequence
from typing import NoReturn

import zenoh
from pydantic import ValidationError

from teleop_runtime.cli import add_settings_arguments, describe, load
from teleop_runtime.closing import SignalFlag, finish
from teleop_runtime.linksec import INSECURE_WARNING
from teleop_runtime.logfmt import LOG_FORMATS, configure_logging
from teleop_runtime.realtime import freeze_heap
from teleop_runtime.settings import link_refusal_of
from vehicle_agent.agent import VehicleAgent, limits_from
from vehicle_agent.backends import make_backend
from vehicle_agent.camera import CameraError
from vehicle_agent.camera_process import CameraArgs, CameraProcess
from vehicle_agent.settings import VehicleSettings
from vehicle_agent.vesc_yaml import apply_vesc_file

log = logging.getLogger("vehicle_agent")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vehicle-agent",
        description="Vehicle side of the wave-variable teleoperation link. Every setting is a "
        "flag below and an environment variable VEHICLE_<NAME> (e.g. VEHICLE_WATCHDOG_S=0.3); "
        "the flag wins.",
    )
    add_settings_arguments(p, VehicleSettings, aliases={"zenoh_config_file": ["--zenoh-config"]})
    p.add_argument("--log-level", default="INFO", help="logging level (default: INFO)")
    p.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default=os.environ.get("VEHICLE_LOG_FORMAT", "text"),
        help="text, or json: one JSON object per line, the audit trail's fields included "
        "(default: text; env VEHICLE_LOG_FORMAT)",
    )
    return p


def load_settings(argv: Sequence[str] | None = None) -> tuple[VehicleSettings, str]:
    """Parse the command line over the environment; exits 2 naming a bad setting. Returns the
    settings and the log level."""
    args = _parser().parse_args(argv)
    settings = load(VehicleSettings, args, "vehicle-agent")
    try:
        settings = apply_vesc_file(settings)
        limits_from(settings)
        refusal = link_refusal_of(settings)
    except ValidationError as e:
        print(f"vehicle-agent: {describe(e, VehicleSettings)}", file=sys.stderr)
        raise SystemExit(2) from None
    except (ValueError, ImportError) as e:
        print(f"vehicle-agent: invalid setting {e}", file=sys.stderr)
        raise SystemExit(2) from None
    if refusal is not None:
        print(f"vehicle-agent: refusing an unauthenticated zenoh link: {refusal}", file=sys.stderr)
        raise SystemExit(2)
    return settings, str(args.log_level)


def camera_args(settings: VehicleSettings) -> CameraArgs:
    """What the camera's process needs from the settings; the sim camera renders the sim
    backend's track (``--track``) from the pose the agent shares with it."""
    return CameraArgs(
        vehicle_id=settings.vehicle_id,
        camera=settings.camera,
        width=settings.camera_width,
        height=settings.camera_height,
        fps=settings.camera_fps,
        quality=settings.camera_quality,
        max_frame_bytes=settings.video_max_frame_bytes,
        track=settings.track if settings.camera == "sim" else None,
        priority=settings.camera_priority,
    )


def _camera(settings: VehicleSettings) -> CameraProcess | None:
    """The ``--camera`` source's process, started (:meth:`CameraProcess.wait_open` tells
    whether it opened), or None for ``--camera none``."""
    if settings.camera == "none":
        return None
    camera = CameraProcess(camera_args(settings))
    camera.spawn()
    return camera


def main(argv: Sequence[str] | None = None) -> int:
    settings, level = load_settings(argv)
    configure_logging(level, _parser().parse_args(argv).log_format)
    if settings.insecure_link:
        log.warning(INSECURE_WARNING)
    on_signal = SignalFlag()

    camera = _camera(settings)  # it starts while the backend opens
    try:
        backend = make_backend(settings)
    except Exception as e:
        log.error("cannot open the %s backend: %s", settings.backend, e)
        if camera is not None:
            camera.stop()
        return 1
    try:
        if camera is not None:
            camera.wait_open()
    except CameraError as e:
        log.error("%s", e)
        backend.close()
        return 1
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    agent = VehicleAgent(settings, backend, camera)
    freeze_heap()  # before the loop starts: the collection it does takes tens of ms
    try:
        try:
            agent.start()
        except zenoh.ZError as e:
            log.error("cannot open zenoh: %s", e)
            return 1
        log.info("ready")
        while not on_signal and not agent.failed.is_set():
            time.sleep(0.05)
        if on_signal.signum is not None:
            log.info("received %s, stopping", signal.Signals(on_signal.signum).name)
    finally:
        agent.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if agent.failed.is_set():
        log.error("stopped after a loop error")
        return 1
    log.info("clean exit")
    return 0


def run() -> NoReturn:
    """The command line's entry point: :func:`main`, then the process ends with its code once
    the agent's shutdown is done (:func:`~teleop_runtime.closing.finish`)."""
    finish(main())


if __name__ == "__main__":
    run()
