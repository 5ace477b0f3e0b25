"""The contract every drive backend meets (simulator, VESC)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from teleop_core.track import Track


@dataclass(frozen=True)
class Measurement:
    """What the car measured at one tick."""

    speed_mps: float
    """Longitudinal speed, m/s (positive forward)."""
    yaw_rate_rps: float
    """Yaw rate, rad/s (positive counter-clockwise)."""
    steering_rad: float
    """Front wheel steering angle actually commanded or measured, rad."""


class DriveBackend(Protocol):
    """A drive backend is stepped once per loop tick from the vehicle loop's thread.

    ``apply`` takes the limited actuator setpoints of this tick (speed setpoint in m/s, steering
    angle in rad, already clamped by the agent's limits) and returns the measurement. ``stop``
    commands zero speed and centred steering at once (used on e-stop, watchdog and exit) and must
    be safe to call more than once. ``close`` releases the hardware.
    """

    name: str

    def apply(self, speed_setpoint_mps: float, steering_rad: float, dt: float) -> Measurement: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class ReportsHealth(Protocol):
    """A backend whose link to the hardware can degrade on its own (the ROS 2 backend's
    odometry) reports it; the agent puts the result in its status as ``backend_health``."""

    def health(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class WorldState:
    """Where a car that knows its world (the simulator on a track) is."""

    pose: tuple[float, float, float]
    """x, y (m) and heading (rad, unwrapped, counter-clockwise) in the track's frame."""
    progress_m: float
    """Progress along the track's centreline from its start, m (unwrapped)."""
    off_track: bool
    """Beyond the track's edges less the car's half width."""
    track: str
    """The track's name."""


@runtime_checkable
class ReportsWorld(Protocol):
    """A backend that knows the car's pose in a world reports it; the agent puts it in its
    status (``pose``, ``progress_m``, ``off_track``, ``track``), and answers the ``track``
    queryable with the track itself."""

    def world(self) -> WorldState: ...

    def world_track(self) -> Track:
        """The track the car drives on (fixed while the backend runs)."""
        ...
