"""The vehicle agent's one settings object (environment prefix ``VEHICLE_``, overridable from the
command line). Every limit is checked here; an invalid value is an error, never a silent clamp."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from teleop_core import params
from teleop_core.track import load_track
from teleop_core.vehicle import VehicleParams
from teleop_runtime.params import limits
from teleop_runtime.settings import ZenohSettings
from vehicle_agent.backends.topics import validate_topic
from vehicle_agent.backends.vesc_calibration import DEFAULT as VESC

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class VehicleSettings(ZenohSettings):
    """All settings of ``vehicle-agent``; env ``VEHICLE_<NAME>`` (``VEHICLE_LISTEN`` and
    ``VEHICLE_CONNECT`` take comma-separated endpoints)."""

    model_config = SettingsConfigDict(
        env_prefix="VEHICLE_", extra="forbid", frozen=True, use_attribute_docstrings=True
    )

    backend: Literal["sim", "vesc", "ros2"] = "sim"
    """Drive backend: the simulator, a VESC on a serial port, or a ROS 2 car over rmw_zenoh."""
    rate: Annotated[float, limits(params.LOOP_RATE_HZ)] = params.LOOP_RATE_HZ.default
    """Loop rate, Hz."""
    status_rate: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 10.0
    """Status publication rate, Hz."""
    serial: str = "/dev/ttyACM0"
    """Serial port of the VESC (``--backend vesc``)."""
    track: str = "oval"
    """Track the simulated car drives on (``--backend sim``): a shipped track (oval,
    figure_eight, circuit) or a track CSV file (docs/course.md's format); it starts at the
    track's start, and its status carries its pose, progress and off-track state."""
    seed: int | None = None
    """Seed of the link emulator's jitter and loss draws; None: fresh entropy."""

    watchdog_s: Positive = 0.3
    """No valid command for this long (vehicle clock, after link emulation) trips the watchdog."""
    decel: Positive = 5.0
    """Braking deceleration on watchdog, e-stop and disarm, m/s²."""
    max_speed: Positive = params.V_MAX.default
    """Speed setpoint limit, m/s (either direction); by default the speed at full command."""
    max_steer_rad: Positive = params.MAX_STEER_RAD.default
    """Steering angle limit, rad (either side); by default the angle at full steering."""
    max_accel: Positive = 10.0
    """Speed setpoint rate limit while driving, m/s²."""
    bumpless_s: Positive = 0.2
    """Time constant over which a proportional servo's offset decays after a mode or ``b`` change
    or a re-arm, s (the actuator command stays continuous)."""
    phase_lock: bool = True
    """Shift the loop's phase so that delayed commands fall due on a tick (teleop_core.phaselock):
    the emulated forward delay is then exact instead of up to half a period off. Undelayed
    commands: the loop ticks ``phase_lock_margin_s`` after they arrive, so they are acted on at
    once (not up to a period later) and never wait for a tick in progress."""
    phase_lock_margin_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 3e-4
    """How long after an undelayed command arrives the phase-locked loop ticks, s (room for the
    arrival's own jitter); less than half a period."""

    v_max: Annotated[float, limits(params.V_MAX)] = params.V_MAX.default
    """Speed at full command and servo clamp, m/s (MATH.md)."""
    servo_gain: Annotated[float, limits(params.SERVO_GAIN)] = params.SERVO_GAIN.default
    """PI servo's integral speed gain k_i: setpoint rate per unit of speed command, m/s²."""
    servo_kp: Annotated[float, limits(params.SERVO_KP)] = params.SERVO_KP.default
    """PI servo's proportional speed gain k_p, m/s per unit command; the servo is passive only
    for k_p >= k_i * time_constant_s (refused otherwise)."""
    steer_gain: Annotated[float, limits(params.STEER_GAIN)] = params.STEER_GAIN.default
    """PI servo's integral steering gain: normalized steering rate per unit command, 1/s."""
    steer_kp: Annotated[float, limits(params.STEER_KP)] = params.STEER_KP.default
    """PI servo's proportional steering gain; passive for steer_kp >= steer_gain *
    steer_time_constant_s (refused otherwise)."""
    time_constant_s: Annotated[float, limits(params.TIME_CONSTANT_S)] = (
        params.TIME_CONSTANT_S.default
    )
    """The car's speed loop lag, s: simulated by the sim backend, and the largest lag the PI
    servo must stay passive for (set it from the real car's, or a bound on it)."""
    steer_time_constant_s: Annotated[float, limits(params.STEER_TIME_CONSTANT_S)] = (
        params.STEER_TIME_CONSTANT_S.default
    )
    """The steering actuator's lag, s (simulated by the sim backend; bounds steer_kp)."""
    wheelbase_m: Annotated[float, limits(params.WHEELBASE_M)] = params.WHEELBASE_M.default
    """Axle distance of the kinematic bicycle (yaw rate), m."""
    plant_max_steer_rad: Annotated[float, limits(params.MAX_STEER_RAD)] = (
        params.MAX_STEER_RAD.default
    )
    """Steering angle at full normalized steering command, rad."""

    vesc_baudrate: Annotated[int, Field(gt=0)] = VESC.baudrate
    """Baud rate of the VESC's serial link (its USB port ignores it), bit/s."""
    vesc_speed_to_erpm_gain: Annotated[float, Field(allow_inf_nan=False)] = VESC.speed_to_erpm_gain
    """ERPM per m/s of wheel speed (f1tenth_system vesc.yaml speed_to_erpm_gain), ERPM/(m/s)."""
    vesc_speed_to_erpm_offset: Annotated[float, Field(allow_inf_nan=False)] = (
        VESC.speed_to_erpm_offset
    )
    """ERPM commanded at zero speed (vesc.yaml speed_to_erpm_offset), ERPM."""
    vesc_steering_to_servo_gain: Annotated[float, Field(allow_inf_nan=False)] = (
        VESC.steering_to_servo_gain
    )
    """Servo position per rad of steering (vesc.yaml steering_angle_to_servo_gain), 1/rad."""
    vesc_steering_to_servo_offset: Annotated[float, Field(allow_inf_nan=False)] = (
        VESC.steering_to_servo_offset
    )
    """Servo position for straight ahead (vesc.yaml steering_angle_to_servo_offset), 0..1."""
    vesc_servo_min: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = VESC.servo_min
    """Smallest servo position the linkage allows (vesc.yaml servo_min), 0..1."""
    vesc_servo_max: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = VESC.servo_max
    """Largest servo position the linkage allows (vesc.yaml servo_max), 0..1."""
    vesc_erpm_limit: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    """Largest ERPM magnitude the VESC is commanded (vesc.yaml speed_max / -speed_min), ERPM;
    None: the speed limit alone. Also narrows max_speed to what it allows."""
    vesc_config: Path | None = None
    """An f1tenth_system vesc.yaml whose calibration (speed_to_erpm_gain, ...,
    servo_min/max, speed_min/max) replaces the VEHICLE_VESC_* values above."""

    camera: str = "none"
    """The car's camera: ``none``, ``sim`` (the simulator's synthetic forward camera; needs
    ``--backend sim``) or a V4L2 device such as ``/dev/video0`` (PyAV, the ``camera`` extra)."""
    camera_width: Annotated[int, Field(ge=16, le=4096)] = 640
    """Camera image width, pixels."""
    camera_height: Annotated[int, Field(ge=16, le=4096)] = 480
    """Camera image height, pixels."""
    camera_fps: Annotated[float, Field(gt=0, le=120, allow_inf_nan=False)] = 30.0
    """Camera frame rate, frames/s."""
    camera_quality: Annotated[int, Field(ge=10, le=100)] = 80
    """JPEG quality of the frames this process encodes (a V4L2 camera's own MJPEG is sent as
    it comes), 10..100."""
    video_max_frame_bytes: Annotated[int, Field(ge=1024, le=4 << 20)] = 256 * 1024
    """Largest JPEG frame sent on ``video``, bytes; a larger one is dropped and counted."""
    camera_priority: Literal["idle", "normal"] = "idle"
    """Scheduling of the camera's own process (``vehicle_agent.camera_process``): ``idle``
    (Linux ``SCHED_IDLE``: it gets only the CPU time nothing else wants, so it never delays
    the control loop; on a saturated machine it loses frames first) or ``normal``."""

    ros_router: str = "tcp/127.0.0.1:7447"
    """Zenoh endpoint of the car's rmw_zenoh router (``--backend ros2``)."""
    ros_domain_id: Annotated[int, Field(ge=0, le=232)] = 0
    """ROS_DOMAIN_ID of the car's ROS 2 graph (``--backend ros2``)."""
    ros_distro: Literal["humble", "jazzy"] = "jazzy"
    """Type hashes the car's rmw_zenoh uses: humble (TypeHashNotSupported) or jazzy (RIHS01,
    also Iron, Kilted and Rolling)."""
    ros_drive_topic: str = "/drive"
    """Topic of the AckermannDriveStamped commands, e.g. an ackermann_mux input like /teleop."""
    ros_odom_topic: str = "/odom"
    """Topic of the car's nav_msgs/Odometry (speed and yaw rate)."""
    ros_odom_timeout_s: Positive = 0.2
    """Odometry older than this is reported stale in the status, s."""

    @field_validator("ros_drive_topic", "ros_odom_topic")
    @classmethod
    def _topic(cls, v: str) -> str:
        return validate_topic(v)

    @field_validator("camera")
    @classmethod
    def _camera(cls, v: str) -> str:
        if v in ("none", "sim") or (v.startswith("/dev/") and len(v) > 5):
            return v
        raise ValueError(f"require none, sim or a V4L2 device path like /dev/video0, got {v!r}")

    @field_validator("track")
    @classmethod
    def _track(cls, v: str) -> str:
        load_track(v)  # a ValueError names the file and line, or the unknown name
        return v

    @field_validator("ros_router")
    @classmethod
    def _router(cls, v: str) -> str:
        proto, sep, addr = v.partition("/")
        if not sep or not proto or not addr:
            raise ValueError(f"require an endpoint like tcp/127.0.0.1:7447, got {v!r}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> VehicleSettings:
        if self.watchdog_s < 2.0 / self.rate:
            raise ValueError("watchdog_s: require watchdog_s >= two loop periods")
        if not self.phase_lock_margin_s < 0.5 / self.rate:
            raise ValueError("phase_lock_margin_s: require less than half a loop period")
        if self.camera == "sim" and self.backend != "sim":
            raise ValueError("camera: the sim camera renders the simulator's pose: --backend sim")
        if self.vesc_servo_min >= self.vesc_servo_max:
            raise ValueError("vesc_servo_min: require vesc_servo_min < vesc_servo_max")
        if not math.isfinite(self.max_speed * self.max_accel):
            raise ValueError("max_speed: require finite limits")
        if self.servo_kp < self.servo_gain * self.time_constant_s:
            raise ValueError(
                f"servo_kp: require servo_kp >= servo_gain * time_constant_s "
                f"({self.servo_gain:g} * {self.time_constant_s:g} = "
                f"{self.servo_gain * self.time_constant_s:g}), got {self.servo_kp:g}: below it "
                "the servo and the car's lag are not passive (docs/math.md)"
            )
        if self.steer_kp < self.steer_gain * self.steer_time_constant_s:
            raise ValueError(
                f"steer_kp: require steer_kp >= steer_gain * steer_time_constant_s "
                f"({self.steer_gain * self.steer_time_constant_s:g}), got {self.steer_kp:g}"
            )
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate

    def vehicle_params(self) -> VehicleParams:
        """The servo's (and the sim backend's) vehicle parameters."""
        return VehicleParams(
            v_max=self.v_max,
            time_constant_s=self.time_constant_s,
            servo_gain=self.servo_gain,
            wheelbase_m=self.wheelbase_m,
            max_steer_rad=self.plant_max_steer_rad,
            steer_time_constant_s=self.steer_time_constant_s,
            steer_gain=self.steer_gain,
            servo_kp=self.servo_kp,
            steer_kp=self.steer_kp,
        )
