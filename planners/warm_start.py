"""What the gradient planners start an optimisation from, and how their options map onto a config."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, TypeVar

import numpy as np

from pa_compare.core.dynamics import ControlBounds
from pa_compare.core.horizon import shift_one_step
from pa_compare.planning.interface import PlannerSpec

ConfigT = TypeVar("ConfigT")
SPEC_FIELDS = frozenset({"horizon_steps", "dt_s", "bounds"})


def initial_guess(
    previous_controls: np.ndarray | None, bounds: ControlBounds, horizon_steps: int, speed_fraction: float = 0.5
) -> np.ndarray:
    """``(H, 2)``: the previous plan shifted by one step (its last control repeated, never wrapped),
    or, with no previous plan, a straight cruise at ``low + speed_fraction (high - low)`` m/s."""
    if previous_controls is not None:
        return shift_one_step(previous_controls)
    low, high = np.asarray(bounds.low, float), np.asarray(bounds.high, float)
    cruise = np.array([low[0] + speed_fraction * (high[0] - low[0]), 0.0])
    return np.tile(bounds.clip(cruise), (horizon_steps, 1))


def config_for_spec(config_type: type[ConfigT], spec: PlannerSpec, planner_name: str, **options: Any) -> ConfigT:
    """``config_type`` with the spec's horizon, step and bounds, and ``options`` (unknown ones raise)."""
    valid = sorted(set(config_type.__dataclass_fields__) - SPEC_FIELDS)  # type: ignore[attr-defined]
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"unknown {planner_name} option(s) {', '.join(unknown)}; valid: {', '.join(valid)}")
    config = config_type(horizon_steps=spec.horizon_steps, dt_s=spec.dt_s, bounds=spec.bounds)  # type: ignore[call-arg]
    return replace(config, **options)
