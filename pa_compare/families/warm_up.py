"""Fill numba's on-disk cache once after installing (``pa-compare precompile``).

The planners' kernels (unicycle and road MPPI, their noise generators, the compiled projections and
rollouts, the newton game solver) are ``@numba.njit(cache=True)``: the first process that calls one
compiles it, about 2-3 minutes of CPU for all of them on the 2-core machine, and writes the machine
code next to the source (``__pycache__``); every later process loads it in milliseconds. Without this
step that cost lands on whoever runs first: the first episode of a sweep, every pool worker that starts
before the cache is written, the first test run.

The warm-up compiles exactly what the experiments use, because it *runs* them: one short episode per
code path (the families' own commands, nothing recorded, in a temporary folder), so every kernel is
compiled for the argument types the planners pass. Results are not touched: a cached kernel is the same
machine code as a freshly compiled one.
"""

from __future__ import annotations

import csv
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pa_compare.experiment.request import RunRequest
from pa_compare.families import family_of

#: Episode length of every warm-up run (s): long enough for warm steps after the first plan.
WARM_UP_TIME_S = 0.3


@dataclass(frozen=True)
class WarmUp:
    """One warm-up run: a scenario, its lambdas and the TOML settings that select a code path."""

    label: str
    scenario: str
    lambdas: tuple[float, ...]
    settings: str = ""


#: Each code path with compiled kernels once: the default noise, the counter-based noise with AR(1)
#: correlation, the newton game solver (IPOPT and fatrop are CasADi's, nothing to compile) and the road.
WARM_UPS: tuple[WarmUp, ...] = (
    WarmUp("single agent, MPPI", "single-agent", (0.0, 5.0)),
    WarmUp(
        "single agent, MPPI with philox AR(1) noise",
        "single-agent",
        (5.0,),
        '[planner_options.mppi]\nnoise = "philox"\nnoise_correlation = 0.5\n',
    ),
    WarmUp("swapping, MPPI and the newton game solver", "swap-sym", (0.0, 2.5), '[game]\nsolver = "newton"\n'),
    WarmUp("road, MPPI", "t-junction", (0.0, 5.0)),
    WarmUp(
        "road, MPPI with philox AR(1) noise",
        "t-junction",
        (5.0,),
        '[planner_options.mppi]\nnoise = "philox"\nnoise_correlation = 0.5\n',
    ),
)


def precompile(report: Callable[[str], None] = print, warm_ups: tuple[WarmUp, ...] = WARM_UPS) -> float:
    """Run every warm-up once (MPPI, one seed, nothing recorded); returns the total CPU seconds.

    ``report`` gets one line per warm-up with its CPU time (the compilation, or a few seconds when the
    cache is already filled). A failing run raises: a kernel that does not compile is a broken install.
    """
    total = 0.0
    with tempfile.TemporaryDirectory(prefix="pa-compare-precompile-") as folder:
        for index, warm_up in enumerate(warm_ups):
            config = Path(folder) / f"warm_up_{index}.toml"
            config.write_text(f"max_time_s = {WARM_UP_TIME_S}\n{warm_up.settings}")
            request = RunRequest(
                scenario=warm_up.scenario,
                lambdas=warm_up.lambdas,
                out_dir=Path(folder) / f"run_{index}",
                config=config,
                record=False,
                fresh=True,
            )
            started = time.process_time()
            family_of(warm_up.scenario).run(request)
            with open(request.out_dir / "results.csv", newline="") as table:
                failed = [row for row in csv.DictReader(table) if row["status"] != "ok"]
            if failed:
                raise RuntimeError(f"precompile: the {warm_up.label} warm-up failed: {failed[0]['error']}")
            spent = time.process_time() - started
            total += spent
            report(f"compiled {warm_up.label}: {spent:.1f} s CPU")
    return total
