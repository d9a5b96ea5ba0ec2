"""What the joint closed loops (swapping: ``N`` unicycles, road: ``N`` bicycles) check and reset
before their first step: one planner per member, an ``(N, S)`` start, fresh planners and model."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from pa_compare.planning.interface import Planner


class Resettable(Protocol):
    """A shared prediction model of a joint loop (the swapping game, the road predictor)."""

    def reset(self) -> None: ...


def joint_start(
    count: int, planners: Sequence[Planner], initial_states: np.ndarray, size: int, member: str
) -> np.ndarray:
    """The loop's start: ``initial_states`` as an ``(count, size)`` float array (a copy).

    Args:
        count: the members of the loop (agents, vehicles).
        planners: one per member.
        initial_states: ``(count, size)`` start states (``size`` = 3 for a unicycle, 5 for a bicycle).
        member: what a member is called in the error messages (``"agent"``, ``"vehicle"``).

    Raises:
        ValueError: naming ``planners`` (not one per member) or ``initial_states`` (another shape).
    """
    if len(planners) != count:
        raise ValueError(f"planners: expected one per {member} ({count}), got {len(planners)}")
    joint = np.array(initial_states, dtype=float)
    if joint.shape != (count, size):
        raise ValueError(f"initial_states: expected shape ({count}, {size}), got {joint.shape}")
    return joint


def reset_for_episode(model: Resettable, planners: Sequence[Planner]) -> None:
    """Reset the shared model, then every planner: nothing of an earlier episode carries over."""
    model.reset()
    for planner in planners:
        planner.reset()
