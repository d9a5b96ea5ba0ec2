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


def apply_overrides(config: Config, overrides: Mapping[str, Any], where: str = "") -> Config:
    """A copy of the dataclass ``config`` with ``overrides`` applied (recursively)."""
    fields = {field.name: field for field in dataclasses.fields(config)}
    changes = {}
    for key, value in overrides.items():
        path = f"{where}{key}"
        if key not in fields:
            raise ValueError(f"{path}: unknown setting; valid: {', '.join(sorted(fields))}")
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, Mapping):
                raise ValueError(f"{path}: expected a table of settings")
            changes[key] = apply_overrides(current, value, where=f"{path}.")
        elif isinstance(current, dict):
            # A table of tables, e.g. planner_options.mppi: merged entry by entry.
            if not isinstance(value, Mapping):
                raise ValueError(f"{path}: expected a table")
            merged = dict(current)
            for name, entry in value.items():
                if not isinstance(entry, Mapping):
                    raise ValueError(f"{path}.{name}: expected a table of settings")
                merged[name] = {**current.get(name, {}), **entry}
            changes[key] = merged
        elif isinstance(current, tuple):
            changes[key] = _as_tuple(value)
        else:
            changes[key] = value
    return dataclasses.replace(config, **changes)


def _as_tuple(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return tuple(_as_tuple(item) for item in value)
    return value


def load_overrides(path: Path) -> dict[str, Any]:
    """Read a TOML file; a syntax error names the file."""
    try:
        with Path(path).open("rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML ({error})") from error
