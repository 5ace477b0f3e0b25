"""The live link and control configuration: the REST model, validation, and a thread-safe store.

One configuration path serves REST, the dashboard and the viser GUI: every change goes through
:meth:`ConfigStore.patch`, which validates the whole merged configuration before applying any of
it (no partial update) and notifies the listeners (operator loop, vehicle publisher, viser,
recorder).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from station.settings import InputName
from teleop_core import params
from teleop_core.modes import (
    PREDICTOR_DEFAULT,
    STEERING_PREDICTOR_DEFAULT,
    Encoder,
    Mode,
    Predictor,
    check_mode_encoder,
)
from teleop_runtime.params import limits

Delay = Annotated[float, limits(params.DELAY_S)]
Jitter = Annotated[float, limits(params.JITTER_S)]
Loss = Annotated[float, limits(params.LOSS)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Impedances(_Strict):
    """Wave impedance ``b`` per channel."""

    speed: Annotated[float, limits(params.B_SPEED)] = params.B_SPEED.default
    steering: Annotated[float, limits(params.B_STEERING)] = params.B_STEERING.default


class ImpedancesPatch(_Strict):
    speed: Annotated[float, limits(params.B_SPEED)] | None = None
    steering: Annotated[float, limits(params.B_STEERING)] | None = None


class LiveConfig(_Strict):
    """What the operator can change while driving (REST ``GET/PATCH /api/config``)."""

    delay_s: Delay = 0.0
    """One-way forward delay (station to vehicle), s."""
    delay_back_s: Delay | None = None
    """One-way back delay, s; null means the same as ``delay_s``."""
    jitter_s: Jitter = 0.0
    loss: Loss = 0.0
    mode: Annotated[Mode, Field(strict=False)] = Mode.WAVE_PREDICTORS
    encoder: Annotated[Encoder, Field(strict=False)] = Encoder.MATCHED
    predictor: Annotated[Predictor, Field(strict=False)] = PREDICTOR_DEFAULT
    """The vehicle-side predictor of the speed channel (modes wave+mj, wave+predictors)."""
    steering_predictor: Annotated[Predictor, Field(strict=False)] = STEERING_PREDICTOR_DEFAULT
    """The vehicle-side predictor of the steering channel: hold by default, since a driver's
    continuous steering is no rest-to-rest movement to extrapolate (docs/course.md)."""
    b: Impedances = Impedances()
    energy_guard: bool = True
    """The passivity layer on the delivered waves (an energy tank sized for the round trip,
    teleop_core.passivity); off only to show what it prevents."""
    input: InputName = "browser"

    @model_validator(mode="after")
    def _combination(self) -> LiveConfig:
        try:
            check_mode_encoder(self.mode, self.encoder)
        except ValueError as exc:
            raise ValueError(f"encoder: {exc}") from None
        return self

    @property
    def back_delay_s(self) -> float:
        return self.delay_s if self.delay_back_s is None else self.delay_back_s

    @property
    def b_pair(self) -> tuple[float, float]:
        return (self.b.speed, self.b.steering)


class ConfigPatch(_Strict):
    """A partial update; absent fields keep their value (``delay_back_s: null`` resets it to
    follow ``delay_s``)."""

    delay_s: Delay | None = None
    delay_back_s: Delay | None = None
    jitter_s: Jitter | None = None
    loss: Loss | None = None
    mode: Annotated[Mode, Field(strict=False)] | None = None
    encoder: Annotated[Encoder, Field(strict=False)] | None = None
    predictor: Annotated[Predictor, Field(strict=False)] | None = None
    steering_predictor: Annotated[Predictor, Field(strict=False)] | None = None
    b: ImpedancesPatch | None = None
    energy_guard: bool | None = None
    input: InputName | None = None


class ConfigError(ValueError):
    """An update that cannot be applied; ``errors`` are pydantic-style ``{loc, msg, type}``."""

    def __init__(self, errors: list[dict[str, Any]]) -> None:
        super().__init__("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors))
        self.errors = errors


Listener = Callable[[LiveConfig, LiveConfig, str], None]


class ConfigStore:
    """The current :class:`LiveConfig`, its version, and who to tell when it changes."""

    def __init__(self, initial: LiveConfig | None = None) -> None:
        self._lock = threading.Lock()
        self._config = initial or LiveConfig()
        self.version = 1
        self._listeners: list[Listener] = []

    @property
    def current(self) -> LiveConfig:
        with self._lock:
            return self._config

    def subscribe(self, listener: Listener) -> None:
        """``listener(old, new, source)`` is called after every applied change, in order."""
        self._listeners.append(listener)

    def check(self, update: dict[str, Any]) -> LiveConfig:
        """What :meth:`patch` would make of ``update`` now, without applying it; ConfigError
        as :meth:`patch` would raise it."""
        with self._lock:
            return self._merged(self._config, update)

    def patch(self, update: dict[str, Any], source: str = "api") -> LiveConfig:
        """Validate ``update`` against the merged configuration and apply it whole, or raise
        :class:`ConfigError` and change nothing."""
        with self._lock:
            old = self._config
            new = self._merged(old, update)
            if new == old:
                return new
            self._config = new
            self.version += 1
        for listener in self._listeners:
            listener(old, new, source)
        return new

    @staticmethod
    def _merged(old: LiveConfig, update: dict[str, Any]) -> LiveConfig:
        try:
            patch = ConfigPatch.model_validate(update)
        except ValidationError as exc:
            raise ConfigError(_errors(exc)) from None
        merged = old.model_dump()
        for name in patch.model_fields_set:
            value = getattr(patch, name)
            if name == "b" and value is not None:
                merged["b"].update({k: v for k, v in value.model_dump().items() if v is not None})
            elif value is not None or name == "delay_back_s":
                merged[name] = value
        try:
            return LiveConfig.model_validate(merged)
        except ValidationError as exc:
            raise ConfigError(_errors(exc)) from None


def _errors(exc: ValidationError) -> list[dict[str, Any]]:
    out = []
    for e in exc.errors():
        loc = tuple(e["loc"])
        msg = e["msg"]
        if not loc and msg.startswith("Value error, encoder:"):
            loc, msg = ("encoder",), msg.removeprefix("Value error, encoder: ")
        out.append({"loc": ["body", *loc], "msg": msg, "type": e["type"]})
    return out
