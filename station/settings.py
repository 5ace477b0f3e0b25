"""The station's one settings object (environment prefix ``STATION_``, overridable from the
command line). Invalid settings are errors naming the setting; nothing is clamped."""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import NoDecode, SettingsConfigDict

from teleop_core import params
from teleop_core.vehicle import VehicleParams
from teleop_runtime.params import limits
from teleop_runtime.settings import ZenohSettings, split_commas

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
InputName = Literal["g29", "browser", "script", "none"]


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` only exposes the server to this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class StationSettings(ZenohSettings):
    """All settings of ``teleop-station``; env ``STATION_<NAME>`` (``STATION_LISTEN`` and
    ``STATION_CONNECT`` take comma-separated endpoints)."""

    model_config = SettingsConfigDict(
        env_prefix="STATION_", extra="forbid", frozen=True, use_attribute_docstrings=True
    )

    host: str = "127.0.0.1"
    """Address the REST API and dashboard bind; anything but loopback requires ``token``."""
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    """TCP port of the REST API and dashboard; 0: any free port."""
    viser_port: Annotated[int, Field(ge=0, le=65535)] = 8080
    """TCP port of the viser live view."""
    viser: bool = True
    """Start the viser live view."""
    viser_controls: bool = False
    """Let the viser view arm the car and change the configuration. Its server checks no token,
    Host or Origin, so anyone who reaches its port (or a web page rebinding a name to it) could
    use them: only on a machine and network you trust. Off, it shows the configuration and keeps
    its e-stop."""
    token: str | None = None
    """Bearer token for every mutating route and both WebSockets; required off loopback."""
    allowed_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Extra ``Origin`` values a WebSocket or a mutating request may come from (the station's
    own are always allowed)."""
    allowed_hosts: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Extra ``Host`` names requests may carry (loopback names and ``host`` are always allowed):
    the name the station is reached by through a proxy or on a LAN, e.g. ``station.lan``."""
    station_name: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    """How the cars and other stations name this station (who drives a car, who asks for it);
    None: ``<host name>:<port>``."""
    input: InputName = "browser"
    """Initial input source."""
    rate: Annotated[float, limits(params.LOOP_RATE_HZ)] = params.LOOP_RATE_HZ.default
    """Operator loop rate, Hz."""
    telemetry_rate: Annotated[float, Field(gt=0, le=200, allow_inf_nan=False)] = 50.0
    """WebSocket telemetry frames per second."""
    config_publish_s: Positive = 0.5
    """The link configuration is re-published this often (and at once on a change), s."""
    time_sync_s: Positive = 0.2
    """Period of the clock-offset round trips to the vehicle's time queryable, s."""
    vehicle_timeout_s: Positive = 1.0
    """No feedback for this long: the vehicle counts as disconnected, s."""
    shutdown_timeout_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 4.5
    """After SIGTERM/SIGINT the process is gone within this, s: the graceful shutdown (e-stop
    first) runs, and whatever still runs after it is cut off (exit code 1, logged)."""
    arm_pulse_s: Positive = 0.3
    """How long an arm request is repeated in the commands, s."""
    ws_queue: Annotated[int, Field(ge=1, le=10000)] = 64
    """Frames a telemetry client may fall behind before it is dropped."""
    ws_deflate: bool = False
    """Offer per-message deflate on the WebSockets. Off by default: the dashboard sits with the
    operator (loopback or a LAN), where compressing 50 telemetry frames a second saves no time
    and costs the station's server about 40 us a frame and a client; on for a dashboard reached
    over a slow link (a 3 kB frame deflates to about 1.3 kB)."""
    g29_device: str | None = None
    """Path of the wheel's event device; None: find it by name."""
    g29_deadzone: Annotated[float, Field(ge=0, lt=0.5, allow_inf_nan=False)] = 0.02
    """Steering dead zone around the wheel's centre, fraction of full lock."""
    g29_invert_steering: bool = False
    """Invert the wheel's steering axis."""
    g29_ff_gain: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.6
    """Force-feedback strength, fraction of the wheel's maximum torque."""
    record_dir: Path = Path("recordings")
    """Directory the MCAP recordings are written to."""
    record_ros2: bool = False
    """Also record the car's odometry as ROS 2 nav_msgs/Odometry (CDR) on /odom, for ROS tools."""
    record_video_every: Annotated[int, Field(ge=0, le=1000)] = 1
    """Record every Nth camera frame the station shows as foxglove.CompressedImage on
    /camera/image (1: full rate; 0: no video in the recordings)."""
    video_timeout_s: Positive = 1.0
    """No camera frame shown for this long is a video outage (the dashboard says so), s."""
    viser_video_rate_hz: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 10.0
    """Camera frames per second the viser view shows (each is decoded there; 0: no video)."""
    foxglove_port: Annotated[int, Field(ge=0, le=65535)] | None = None
    """TCP port of the Foxglove WebSocket server (live channels as in the recordings); None: off."""
    web_dir: Path | None = None
    """The dashboard's files; None: the repository's ``web/``."""
    seed: int | None = None
    """Seed of the back-link emulator's jitter and loss; None: fresh entropy."""

    model_v_max: Annotated[float, limits(params.V_MAX)] = params.V_MAX.default
    """Smith predictor's vehicle model (separate from the car, MATH.md): speed at full
    command, m/s."""
    model_time_constant_s: Annotated[float, limits(params.TIME_CONSTANT_S)] = (
        params.TIME_CONSTANT_S.default
    )
    """Smith model's speed loop time constant, s."""
    model_servo_gain: Annotated[float, limits(params.SERVO_GAIN)] = params.SERVO_GAIN.default
    """Smith model's PI servo integral speed gain, m/s²."""
    model_servo_kp: Annotated[float, limits(params.SERVO_KP)] = params.SERVO_KP.default
    """Smith model's PI servo proportional speed gain, m/s per unit command."""
    model_steer_gain: Annotated[float, limits(params.STEER_GAIN)] = params.STEER_GAIN.default
    """Smith model's PI servo integral steering gain, 1/s."""
    model_steer_kp: Annotated[float, limits(params.STEER_KP)] = params.STEER_KP.default
    """Smith model's PI servo proportional steering gain."""
    model_steer_time_constant_s: Annotated[float, limits(params.STEER_TIME_CONSTANT_S)] = (
        params.STEER_TIME_CONSTANT_S.default
    )
    """Smith model's steering actuator time constant, s."""
    model_wheelbase_m: Annotated[float, limits(params.WHEELBASE_M)] = params.WHEELBASE_M.default
    """Smith model's wheelbase, m."""
    model_max_steer_rad: Annotated[float, limits(params.MAX_STEER_RAD)] = (
        params.MAX_STEER_RAD.default
    )
    """Smith model's steering angle at full steering command, rad."""

    @field_validator("allowed_origins", "allowed_hosts", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_commas(v)

    @field_validator("station_name")
    @classmethod
    def _station_name(cls, v: str | None) -> str | None:
        if v is not None and not v.isprintable():
            raise ValueError("require printable characters")
        return v

    @field_validator("token")
    @classmethod
    def _token(cls, v: str | None) -> str | None:
        if v is not None and len(v) < 8:
            raise ValueError("require a token of at least 8 characters")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> StationSettings:
        if not is_loopback(self.host) and self.token is None:
            raise ValueError(
                f"token: binding {self.host} (not loopback) requires a token "
                "(--token or STATION_TOKEN): the API drives a car"
            )
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate

    def model_params(self) -> VehicleParams:
        return VehicleParams(
            v_max=self.model_v_max,
            time_constant_s=self.model_time_constant_s,
            servo_gain=self.model_servo_gain,
            wheelbase_m=self.model_wheelbase_m,
            max_steer_rad=self.model_max_steer_rad,
            steer_time_constant_s=self.model_steer_time_constant_s,
            steer_gain=self.model_steer_gain,
            servo_kp=self.model_servo_kp,
            steer_kp=self.model_steer_kp,
        )
