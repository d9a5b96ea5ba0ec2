"""The experiment families and their registry, which the CLI dispatches on.

A family is one package that says everything about its experiment: its scenarios, closed loop,
episode, metrics, summary table, figure and recorder, and a ``command`` module with
``run_command(RunRequest) -> ExperimentOutcome``. The registry below only names them (importing it
loads no family), so ``pa-compare list`` answers at once.

Adding a family: write the package, add a ``Family`` to ``FAMILIES``; its planners are those whose
``PlannerEntry`` solves its ``problem_kind``.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Mapping
from dataclasses import dataclass

from pa_compare.planning.interface import ProblemKind


@dataclass(frozen=True)
class Family:
    """One experiment family.

    Attributes:
        name: the family's name (its package under ``pa_compare.families``).
        problem_kind: the planning problem its scenarios pose.
        scenarios: CLI scenario names and what each is.
        patterns: regular expressions for further scenario names (``circle-6``, ``FILE.xml``).
    """

    name: str
    problem_kind: ProblemKind
    scenarios: Mapping[str, str]
    patterns: tuple[str, ...] = ()

    def handles(self, scenario: str) -> bool:
        return scenario in self.scenarios or any(re.fullmatch(pattern, scenario) for pattern in self.patterns)

    def run(self, request):
        """Run ``request`` (a ``RunRequest``) with this family's ``command.run_command``."""
        command = importlib.import_module(f"pa_compare.families.{self.name}.command")
        return command.run_command(request)


SINGLE_AGENT = Family(
    name="single_agent",
    problem_kind=ProblemKind.UNICYCLE_SINGLE,
    scenarios={"single-agent": "one unicycle, goals A/B, observer with a wrong prior (paper Sec. 5.3)"},
)
SWAPPING = Family(
    name="swapping",
    problem_kind=ProblemKind.UNICYCLE_GAME,
    scenarios={
        "swap-sym": "four unicycles on a 15 m square swap with the opposite corner (paper Table 1)",
        "swap-unsym": "four unicycles, two crossing swaps of unequal length (paper Table 1)",
        "double-cross": "four unicycles, two horizontal and two vertical crossings (paper Table 1)",
        "circle-N": "N = 2..8 unicycles on a circle swap with the antipode (scaling), e.g. circle-6",
        "table-1": "swap-sym, swap-unsym and double-cross together: the paper's Table 1",
    },
    patterns=(r"circle-\d+",),
)
ROAD = Family(
    name="road",
    problem_kind=ProblemKind.BICYCLE_ROAD,
    scenarios={
        "t-junction": "a minor-road vehicle turns left across a main-road vehicle's lane (paper Table 2)",
        "lane-merge": "a vehicle in an ending lane merges next to a main-lane vehicle (paper Table 2)",
        "t-junction-3": "the T-junction with oncoming traffic: the turning vehicle crosses one lane, merges into the other",
        "table-2": "t-junction and lane-merge together: the paper's Table 2",
        "table-3": "the ego among replayed human-model (SUMO) traffic, learned predictor, human L2: the paper's "
        "Table 3 (--scenes DIR: any folder of CommonRoad scenes)",
        "FILE.xml": "a CommonRoad scenario file (lanelets and planning problems; the commonroad extra)",
    },
    patterns=(r".+\.xml",),
)

FAMILIES: tuple[Family, ...] = (SINGLE_AGENT, SWAPPING, ROAD)


def family_of(scenario: str) -> Family:
    """The family that runs ``scenario``; an unknown name raises ``KeyError`` listing the valid ones."""
    for family in FAMILIES:
        if family.handles(scenario):
            return family
    valid = ", ".join(name for family in FAMILIES for name in family.scenarios)
    raise KeyError(f"unknown scenario {scenario!r}; valid scenarios: {valid}")
