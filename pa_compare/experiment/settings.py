"""Guard a resumed results table against a change of settings.

Resuming skips every run whose key (scenario, planner, lambda, seed) is in the table, so rows made
with other scenario settings (another KL surrogate, another observer width) would be silently mixed
with new ones. The settings a table was made with are kept in a JSON file beside it; resuming with
different settings is an error that names the settings that differ.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def settings_of(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) frozen dataclass configuration; tuples and arrays become lists."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=_as_list))


def _as_list(value: Any) -> Any:
    """Arrays (e.g. lane vertices) as nested lists; anything else JSON cannot take is an error."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"settings: {type(value).__name__} is not JSON serialisable")


def _flatten(settings: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in settings.items():
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def check_settings(path: Path, settings: Mapping[str, Any], results_exist: bool) -> None:
    """Record ``settings`` at ``path``, or, if a results table exists, check they match the recorded ones.

    Args:
        path: the settings file beside the results table (JSON).
        settings: this sweep's settings (``settings_of``).
        results_exist: whether the results table already has rows to resume.

    Raises:
        ValueError: the table was made with other settings (the message lists each that differs),
            or it has rows but no settings file.
    """
    path = Path(path)
    settings = json.loads(json.dumps(settings))
    if results_exist and not path.exists():
        raise ValueError(
            f"{path.parent}: it holds results but no record of their settings ({path.name}), so a resumed "
            "sweep could mix two configurations; start afresh (--fresh) or use another output folder"
        )
    if results_exist:
        before, now = _flatten(json.loads(path.read_text())), _flatten(settings)
        differences = [
            f"{name}: {before.get(name, '(unset)')!r} -> {now.get(name, '(unset)')!r}"
            for name in sorted(set(before) | set(now))
            if before.get(name, "(unset)") != now.get(name, "(unset)")
        ]
        if differences:
            raise ValueError(
                f"{path.parent}: its results were made with other settings ({'; '.join(differences)}); "
                "start afresh (--fresh) or use another output folder"
            )
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(settings, indent=2, sort_keys=True) + "\n")
    os.replace(partial, path)
