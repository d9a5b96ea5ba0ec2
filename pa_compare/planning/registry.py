"""The planner registry: planners by name, found through one entry-point group.

``pa_compare`` never imports ``planners/`` or ``legibility/``: planners are found through the
``pa_compare.planners`` entry-point group. Each entry point names a ``PlannerEntry``, which says which
problem kinds the planner solves (``ProblemKind``) with one factory per kind; a factory is a callable
or a ``"module:attribute"`` string imported on first use, so listing the planners imports none of
their numerical code. A researcher adds a planner from their own package by declaring, in its
``pyproject.toml``::

    [project.entry-points."pa_compare.planners"]
    my_planner = "my_package.entry:MY_PLANNER"

with, in ``my_package/entry.py``::

    MY_PLANNER = PlannerEntry(factories={ProblemKind.UNICYCLE_SINGLE: "my_package.planner:make"})

where ``make(spec: PlannerSpec, **options) -> Planner``. Asking for a planner on a problem kind it
does not declare is an ``UnsupportedPlannerError`` naming the planners that do solve it.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

from pa_compare.planning.interface import Planner, PlannerSpec, ProblemKind, RoadPlannerSpec

ENTRY_POINT_GROUP = "pa_compare.planners"

PlannerFactory = Callable[..., Planner]


class UnsupportedPlannerError(ValueError):
    """A planner asked for a problem kind it does not solve."""


@dataclass(frozen=True)
class PlannerEntry:
    """One registered planner.

    Attributes:
        factories: a factory per problem kind the planner solves: ``factory(spec, **options) ->
            Planner``, or the factory's ``"module:attribute"`` path, imported on first use.
        uses_predictability_weight: whether the planner reads lambda; a sweep runs a planner that
            does not (the legibility baseline) once, at lambda 0.
        description: one line for ``pa-compare list``.
    """

    factories: Mapping[ProblemKind, PlannerFactory | str]
    uses_predictability_weight: bool = True
    description: str = ""
    _loaded: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.factories:
            raise ValueError("factories: a planner must solve at least one problem kind")
        for kind in self.factories:
            if not isinstance(kind, ProblemKind):
                raise TypeError(f"factories: keys are ProblemKind members, got {kind!r}")

    @property
    def kinds(self) -> tuple[ProblemKind, ...]:
        """The problem kinds this planner solves, in ``ProblemKind`` order."""
        return tuple(kind for kind in ProblemKind if kind in self.factories)

    def factory(self, kind: ProblemKind) -> PlannerFactory:
        if kind not in self._loaded:
            factory = self.factories[kind]
            if isinstance(factory, str):
                module, _, attribute = factory.partition(":")
                factory = getattr(importlib.import_module(module), attribute)
            self._loaded[kind] = factory
        return self._loaded[kind]


def available_planners() -> dict[str, Any]:
    """Registered planners by name: their entry points, not yet loaded."""
    return {entry.name: entry for entry in entry_points(group=ENTRY_POINT_GROUP)}


def check_planner_names(names: Iterable[str]) -> None:
    """Raise ``KeyError`` naming the unknown ones and listing the valid planners."""
    registry = available_planners()
    unknown = sorted(set(names) - set(registry))
    if unknown:
        valid = ", ".join(sorted(registry)) or "(none installed)"
        raise KeyError(f"unknown planner(s) {', '.join(unknown)}; valid planners: {valid}")


@functools.cache
def planner_entry(name: str) -> PlannerEntry:
    """The ``PlannerEntry`` registered as ``name``; unknown names raise listing the valid ones."""
    check_planner_names([name])
    entry = available_planners()[name].load()
    if not isinstance(entry, PlannerEntry):
        raise TypeError(f"planner {name!r}: its entry point must name a PlannerEntry, got {type(entry).__name__}")
    return entry


def planners_for(kind: ProblemKind) -> list[str]:
    """Names of the registered planners that solve ``kind``, sorted."""
    return sorted(name for name in available_planners() if kind in planner_entry(name).kinds)


def check_planners_solve(names: Iterable[str], kind: ProblemKind, problem: str | None = None) -> None:
    """Raise ``KeyError`` for unknown names and ``UnsupportedPlannerError`` for planners that do not
    solve ``kind``, naming the planners that do; ``problem`` describes it to the user."""
    names = list(names)
    check_planner_names(names)
    refused = [name for name in names if kind not in planner_entry(name).kinds]
    if refused:
        able = ", ".join(planners_for(kind)) or "(none installed)"
        what = problem or kind.value
        raise UnsupportedPlannerError(
            f"planner(s) {', '.join(refused)} cannot solve {what} ({kind.value}); planners that can: {able}"
        )


def uses_predictability_weight(name: str) -> bool:
    """Whether planner ``name`` reads lambda (``PlannerEntry.uses_predictability_weight``)."""
    return planner_entry(name).uses_predictability_weight


def make_planner(name: str, spec: PlannerSpec | RoadPlannerSpec, **options: Any) -> Planner:
    """Build planner ``name`` for ``spec.kind``; unknown names and unsupported kinds raise, naming the valid ones."""
    check_planners_solve([name], spec.kind)
    return planner_entry(name).factory(spec.kind)(spec, **options)
