"""Names of variants and runs: entity prefixes in recordings and file names of per-run recordings.

Shared by the experiment machinery (which names files) and the recorders (which name entities), so
it lives in the core, free of rerun.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

ENTITY_PART = re.compile(r"^[A-Za-z0-9_\-]+$")


def number_name(value: float) -> str:
    """An entity-safe spelling of a number: ``2.5 -> "2p5"``, ``10.0 -> "10"``, ``-1 -> "m1"``.

    Rerun escapes ``.``, ``=`` and spaces in entity paths, and blueprint filters then no longer
    match what a reader types, so numbers are spelled without them.
    """
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"value: must be finite, got {value}")
    text = repr(value)
    if text.endswith(".0"):
        text = text[:-2]
    return text.replace("-", "m").replace("+", "").replace(".", "p")


def variant_path(planner: str, lambda_value: float) -> str:
    """The entity prefix of one ``(planner, predictability weight)`` variant, e.g. ``mppi/lambda_2p5``."""
    return check_variant(f"{planner}/lambda_{number_name(lambda_value)}")


def run_recording_path(runs_dir: str | Path, scenario: str, planner: str, lambda_value: float, seed: int) -> Path:
    """Where ``--record-all`` writes one run, e.g. ``runs/single-agent_mppi_lambda_2p5_seed_3.rrd``."""
    return Path(runs_dir) / f"{scenario}_{planner}_lambda_{number_name(lambda_value)}_seed_{int(seed)}.rrd"


def check_variant(variant: str) -> str:
    """Return ``variant`` if every ``/``-separated part is made of letters, digits, ``_`` and ``-``."""
    parts = variant.split("/")
    if not all(ENTITY_PART.match(part) for part in parts):
        raise ValueError(
            f"variant: {variant!r} is not entity-safe; use '/'-separated parts of letters, digits, "
            "'_' and '-' (e.g. variant_path('mppi', 2.5) == 'mppi/lambda_2p5')"
        )
    return variant
