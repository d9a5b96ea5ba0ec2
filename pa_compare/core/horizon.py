"""Receding-horizon bookkeeping shared by every planner and by the game prediction."""

from __future__ import annotations

import numpy as np


def shift_one_step(sequence: np.ndarray, axis: int = 0) -> np.ndarray:
    """The warm-start shift of every planner and of the game: drop step 0 along ``axis`` and repeat
    the last step (never wrap the first step around to the end, docs/design.md, "MPPI")."""
    sequence = np.asarray(sequence)
    return np.concatenate(
        (np.take(sequence, np.arange(1, sequence.shape[axis]), axis=axis), np.take(sequence, [-1], axis=axis)),
        axis=axis,
    )
