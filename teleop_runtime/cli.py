"""Command lines generated from a settings model: every field is a flag, and the help text is the
field's docstring, its default and its environment variable.

A flag ``--name-with-dashes`` per field ``name_with_dashes``; values are handed to the settings
model as the strings typed (pydantic parses them exactly as it parses the environment), so a bad
value is reported by the model, naming the setting, its flag and its variable, and the process
exits 2. Booleans are ``--name`` / ``--no-name``; list fields repeat the flag (``--listen A
--listen B``) or take commas (``--listen A,B``); a ``Literal`` field lists its choices.
Fields the command line must not set (a secret better kept in the environment, say) can be left
out with ``exclude``.
"""

from __future__ import annotations

import argparse
import sys
import types
import typing
from collections.abc import Iterable, Sequence
from enum import Enum
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from pydantic import ValidationError
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings

S = TypeVar("S", bound=BaseSettings)


def flag(name: str) -> str:
    """The command-line flag of a field: ``watchdog_s`` -> ``--watchdog-s``."""
    return "--" + name.replace("_", "-")


def env_var(model: type[BaseSettings], name: str) -> str:
    """The environment variable of a field: the model's prefix and the name in capitals."""
    prefix = str(model.model_config.get("env_prefix", ""))
    return (prefix + name).upper()


def _strip_optional(annotation: Any) -> Any:
    origin = get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return _strip_optional(args[0])
    if origin is typing.Annotated:
        return _strip_optional(get_args(annotation)[0])
    return annotation


def _choices(annotation: Any) -> list[str] | None:
    a = _strip_optional(annotation)
    if get_origin(a) is Literal:
        return [str(v) for v in get_args(a)]
    if isinstance(a, type) and issubclass(a, Enum):
        return [str(m.value) for m in a]
    return None


def _is_bool(annotation: Any) -> bool:
    return _strip_optional(annotation) is bool


def _is_list(annotation: Any) -> bool:
    return get_origin(_strip_optional(annotation)) in (list, tuple, set)


def _metavar(annotation: Any) -> str:
    a = _strip_optional(annotation)
    if a is int:
        return "N"
    if a is float:
        return "X"
    if a is Path:
        return "PATH"
    return "TEXT"


def _default_text(info: FieldInfo) -> str:
    value = info.get_default(call_default_factory=True, validated_data={})
    if value is None:
        return "none"
    if isinstance(value, list | tuple | set):
        return ",".join(str(v) for v in value) if value else "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, Enum):
        return str(value.value)
    return str(value)


def help_text(model: type[BaseSettings], name: str, info: FieldInfo) -> str:
    """The field's docstring (first paragraph, reST markup dropped), default and variable."""
    doc = (info.description or "").split("\n\n")[0]
    doc = " ".join(doc.replace("``", "").split())
    default = _default_text(info)
    # argparse formats help with %-placeholders
    text = f"{doc} (default: {default}; env {env_var(model, name)})"
    return text.replace("%", "%%")


def add_settings_arguments(
    parser: argparse.ArgumentParser,
    model: type[BaseSettings],
    exclude: Iterable[str] = (),
    aliases: dict[str, Sequence[str]] | None = None,
) -> None:
    """One flag per field of ``model`` (except ``exclude``), each defaulting to "not given";
    ``aliases`` adds other spellings of a field's flag (``{"zenoh_config_file":
    ["--zenoh-config"]}``)."""
    skip = set(exclude)
    prefix = model.model_config.get("env_prefix", "")
    group = parser.add_argument_group(
        "settings",
        f"each also set by the environment variable named ({prefix}<NAME>); a flag wins over "
        "the variable",
    )
    for name, info in model.model_fields.items():
        if name in skip:
            continue
        kwargs: dict[str, Any] = {
            "dest": name,
            "default": argparse.SUPPRESS,
            "help": help_text(model, name, info),
        }
        if _is_bool(info.annotation):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif _is_list(info.annotation):
            kwargs["action"] = "append"
            kwargs["metavar"] = "VALUE"
        else:
            choices = _choices(info.annotation)
            if choices is not None:
                kwargs["choices"] = choices
                kwargs["metavar"] = "{" + ",".join(choices) + "}"
            else:
                kwargs["metavar"] = _metavar(info.annotation)
        group.add_argument(flag(name), *(aliases or {}).get(name, ()), **kwargs)


def overrides(args: argparse.Namespace, model: type[BaseSettings]) -> dict[str, Any]:
    """The settings the command line gave, as keyword arguments for ``model``; a repeated list
    flag's values are joined with commas (the models split them as they split the variable)."""
    given: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        if name not in vars(args):
            continue
        value = getattr(args, name)
        if _is_list(info.annotation) and isinstance(value, list):
            value = ",".join(value)
        given[name] = value
    return given


def describe(exc: ValidationError, model: type[BaseSettings]) -> str:
    """One line per error: ``invalid setting NAME (--flag / PREFIX_NAME): why``.

    A model validator's error has no location; its message starts with ``name:`` by this
    project's convention, which names the setting.
    """
    lines = []
    for err in exc.errors():
        loc = [str(x) for x in err["loc"]]
        msg = str(err["msg"]).removeprefix("Value error, ")
        if loc:
            name = loc[0]
        else:
            head, sep, rest = msg.partition(":")
            name, msg = (head, rest.strip()) if sep and " " not in head else ("settings", msg)
        if name in model.model_fields:
            lines.append(f"invalid setting {name} ({flag(name)} / {env_var(model, name)}): {msg}")
        else:
            lines.append(f"invalid setting {name}: {msg}")
    return "\n".join(lines)


def load(model: type[S], args: argparse.Namespace, prog: str) -> S:
    """The settings from ``args`` over the environment; exits 2 with :func:`describe` on error."""
    try:
        return model(**overrides(args, model))
    except ValidationError as e:
        print(f"{prog}: {describe(e, model)}", file=sys.stderr)
        raise SystemExit(2) from None


def settings_flags(model: type[BaseSettings], exclude: Sequence[str] = ()) -> dict[str, str]:
    """Flag -> environment variable for every field (for tests and docs)."""
    return {flag(n): env_var(model, n) for n in model.model_fields if n not in exclude}
