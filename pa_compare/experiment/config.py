"""Map a TOML file (or any nested mapping) onto the frozen config dataclasses.

Every key must name a field; an unknown key is an error that lists the valid ones, so a typo never
silently leaves a default in place. Nested dataclasses (``cost``, ``bounds``) take nested tables,
tuples are built from lists, and the result is validated by the dataclasses' own checks.

Example ``single-agent.toml``::

    prediction_std_m = 0.5
    likelihood_std_m = 1.0
    predicted_speed_mps = 1.6

    [cost]
    kl_method = "variational"

    [planner_options.mppi]
    temperature = 1.0
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

Config = TypeVar("Config")

#: What a dataclass's own checks may raise for a bad value; ``apply_overrides`` reports each as a
#: ``ConfigError`` naming the setting.
_VALUE_ERRORS = (ValueError, TypeError, LookupError, ArithmeticError, AttributeError)


class ConfigError(ValueError):
    """A config file or mapping that cannot be applied; the message starts with the setting's dotted
    path (``cost.discount: ...``) or, for a file that cannot be read, the file."""


def apply_overrides(config: Config, overrides: Mapping[str, Any], where: str = "") -> Config:
    """A copy of the dataclass ``config`` with ``overrides`` applied (recursively).

    Raises ``ConfigError`` (a ``ValueError``) naming the setting: an unknown key (listing the valid
    ones), a value of the wrong type (a table for a number, a number for a table, text for a number,
    ...), or a value the dataclass's own checks reject.
    """
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"{where.rstrip('.') or 'config'}: expected a table of settings, got {_kind(overrides)}")
    fields = {field.name: field for field in dataclasses.fields(config) if field.init}
    changes = {}
    for key, value in overrides.items():
        path = f"{where}{key}"
        if key not in fields:
            raise ConfigError(f"{path}: unknown setting; valid: {', '.join(sorted(fields))}")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{path}: expected a table of settings, got {_kind(value)}")
            changes[key] = apply_overrides(current, value, where=f"{path}.")
        elif isinstance(current, dict):
            # A table of tables, e.g. planner_options.mppi: merged entry by entry.
            if not isinstance(value, Mapping):
                raise ConfigError(f"{path}: expected a table, got {_kind(value)}")
            merged = dict(current)
            for name, entry in value.items():
                if not isinstance(entry, Mapping):
                    raise ConfigError(f"{path}.{name}: expected a table of settings, got {_kind(entry)}")
                defaults = current.get(name, {})
                for option, option_value in entry.items():  # a setting with a default keeps its kind
                    if option in defaults:
                        _check_type(f"{path}.{name}.{option}", defaults[option], option_value)
                merged[name] = {**defaults, **entry}
            changes[key] = merged
        else:
            _check_type(path, current, value)
            changes[key] = _as_tuple(value) if isinstance(current, tuple) else value
    try:
        return dataclasses.replace(config, **changes)
    except _VALUE_ERRORS as error:
        raise ConfigError(_naming(str(error), where, list(changes))) from error


def _check_type(path: str, current: Any, value: Any) -> None:
    """Raise unless ``value`` has the kind of the default ``current`` (a number for a number, ...)."""
    if current is None:
        return  # an optional setting: its dataclass checks the value
    if isinstance(current, bool):
        ok, expected = isinstance(value, bool), "true or false"
    elif isinstance(current, (int, float)):
        ok, expected = isinstance(value, (int, float)) and not isinstance(value, bool), "a number"
    elif isinstance(current, str):
        ok, expected = isinstance(value, str), "a string"
    elif isinstance(current, tuple):
        ok, expected = isinstance(value, (list, tuple)), "an array"
    else:
        return
    if not ok:
        raise ConfigError(f"{path}: expected {expected}, got {_kind(value)}")


def _kind(value: Any) -> str:
    kinds = {bool: "a boolean", int: "a number", float: "a number", str: "a string", list: "an array"}
    kind = next((name for cls, name in kinds.items() if isinstance(value, cls)), None)
    if kind is None:
        kind = "a table" if isinstance(value, Mapping) else type(value).__name__
    return f"{kind} ({value!r})" if not isinstance(value, Mapping) else kind


def _naming(message: str, where: str, keys: list[str]) -> str:
    """``message`` of a dataclass check, led by the setting's path if it does not name one already."""
    if any(message.startswith(f"{key}:") or message.startswith(f"{key} ") for key in keys):
        return f"{where}{message}"
    if where and message.startswith(where):
        return message
    named = ", ".join(f"{where}{key}" for key in keys) or where.rstrip(".") or "config"
    return f"{named}: {message}"


def _as_tuple(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return tuple(_as_tuple(item) for item in value)
    return value


def load_overrides(path: Path) -> dict[str, Any]:
    """Read a TOML file; a missing or unreadable file or a syntax error is a ``ConfigError`` naming it."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read it ({error.strerror or error})") from error
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from error
