"""Settings both processes have: which vehicle, how to reach the other side over zenoh, and how
the control loop is scheduled (:mod:`teleop_runtime.realtime`).

Each process's one settings object (``StationSettings``, ``VehicleSettings``) inherits these
fields and their validation, and adds its own environment prefix and fields.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from teleop_core.keys import validate_vehicle_id


def split_commas(v: object) -> object:
    """``"a, b"`` from the environment as ``["a", "b"]``; lists pass through."""
    if isinstance(v, str):
        return [e.strip() for e in v.split(",") if e.strip()]
    return v


class ZenohSettings(BaseSettings):
    # attribute docstrings become the fields' descriptions: the command lines' help text
    model_config = SettingsConfigDict(use_attribute_docstrings=True)

    vehicle_id: str = "car0"
    """Vehicle id in the zenoh keys (``teleop/<vehicle_id>/...``)."""
    listen: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Zenoh endpoints to listen on, e.g. ``tcp/0.0.0.0:7447``; empty: zenoh's default."""
    connect: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Zenoh endpoints to connect to (a router in client mode, or a peer)."""
    mode: Literal["peer", "client"] = "peer"
    """Zenoh mode: peer (the default, no router needed) or client of a router."""
    multicast_scouting: bool = False
    """Zenoh multicast scouting; off unless asked for (explicit endpoints instead)."""
    zenoh_config_file: Path | None = None
    """A zenoh JSON5 config the zenoh settings are written over (TLS, login); None: none."""
    insecure_link: bool = False
    """Accept a zenoh endpoint beyond loopback without mutual TLS (teleop_runtime.linksec):
    anyone who reaches it can then drive the car."""
    loop_priority: Annotated[int, Field(ge=0, le=99)] = 20
    """``SCHED_FIFO`` priority of the control loop's thread; 0: normal scheduling. Without the
    privilege the loop runs at normal priority (a warning in the log)."""
    switch_interval_s: Annotated[float, Field(gt=0, le=0.1, allow_inf_nan=False)] = 0.0002
    """The process's GIL switch interval while the loop sleeps, s: the longest the loop waits
    for the interpreter after waking while another thread (REST, viser, zenoh) runs Python."""
    tick_switch_interval_s: Annotated[float, Field(gt=0, le=0.1, allow_inf_nan=False)] = 0.005
    """The GIL switch interval while the loop runs a tick, s: other threads wait this long
    before they cut in (Python's default; long enough for a whole tick)."""

    @field_validator("listen", "connect", mode="before")
    @classmethod
    def _split_endpoints(cls, v: object) -> object:
        return split_commas(v)

    @field_validator("vehicle_id")
    @classmethod
    def _vehicle_id(cls, v: str) -> str:
        return validate_vehicle_id(v)

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            proto, sep, addr = e.partition("/")
            if not sep or not proto or not addr:
                raise ValueError(f"require endpoints like tcp/127.0.0.1:7447, got {e!r}")
        return v

    @model_validator(mode="after")
    def _client_connects(self) -> ZenohSettings:
        if self.mode == "client" and not self.connect:
            raise ValueError("connect: client mode needs at least one --connect endpoint")
        return self


def link_refusal_of(settings: ZenohSettings) -> str | None:
    """Why these settings' zenoh link would be unauthenticated beyond loopback (and
    ``insecure_link`` is not set), or None. Raises ValueError if the config file is unusable."""
    from teleop_runtime.linksec import link_refusal
    from teleop_runtime.zenoh_io import zenoh_config

    s = settings
    try:
        conf = zenoh_config(s.mode, s.listen, s.connect, s.multicast_scouting, s.zenoh_config_file)
    except Exception as exc:  # zenoh raises its own ZError for a missing or invalid file
        raise ValueError(f"zenoh_config_file: {exc}") from None
    if s.insecure_link:
        return None
    return link_refusal(conf)
