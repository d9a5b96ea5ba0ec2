"""The planner registry (``pa_compare.planning.registry``) and the CLI's use of it.

Fake planners are registered by replacing ``available_planners`` (the entry-point lookup) and clearing
``planner_entry``'s cache, so the registry's own code (loading, kind checks, messages, dispatch) runs
on planners whose kinds the test chooses; the real entry points are checked through ``pa-compare list``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from pa_compare import cli
from pa_compare.costs.road import RoadCostConfig
from pa_compare.costs.unicycle import CostConfig
from pa_compare.families import FAMILIES, Family, family_of
from pa_compare.planning import registry
from pa_compare.planning.interface import PlannerSpec, ProblemKind, RoadPlannerSpec
from pa_compare.planning.registry import (
    PlannerEntry,
    UnsupportedPlannerError,
    check_planners_solve,
    make_planner,
    planner_entry,
    planners_for,
)

UNICYCLE_SINGLE, UNICYCLE_GAME, BICYCLE_ROAD = ProblemKind


class FakeEntryPoint:
    """What ``available_planners`` maps a name to: something whose ``load()`` gives the entry."""

    def __init__(self, name: str, entry: object):
        self.name, self._entry = name, entry

    def load(self) -> object:
        return self._entry


def built_by(kind: ProblemKind):
    """A factory that returns what it was called with, tagged with ``kind``."""

    def factory(spec, **options):
        return (kind, spec, options)

    return factory


@pytest.fixture
def fake_registry(monkeypatch):
    """``install(names_to_entries, keep_real=False)`` registers fake planners for the test."""
    real = registry.available_planners()

    def install(entries: dict[str, object], keep_real: bool = False) -> None:
        fakes = {name: FakeEntryPoint(name, entry) for name, entry in entries.items()}
        planners = {**(real if keep_real else {}), **fakes}
        monkeypatch.setattr(registry, "available_planners", lambda: planners)
        monkeypatch.setattr(cli, "available_planners", lambda: planners)  # imported by name for `list`
        planner_entry.cache_clear()

    planner_entry.cache_clear()
    yield install
    planner_entry.cache_clear()  # monkeypatch restores available_planners; drop the fakes' entries


# --- PlannerEntry ---------------------------------------------------------------------------------


def test_an_entry_must_solve_some_kind_and_keys_must_be_problem_kinds():
    with pytest.raises(ValueError, match="at least one problem kind"):
        PlannerEntry(factories={})
    # "unicycle_single" equals the StrEnum member as a string, but is not one
    with pytest.raises(TypeError, match="ProblemKind members, got 'unicycle_single'"):
        PlannerEntry(factories={"unicycle_single": built_by(UNICYCLE_SINGLE)})
    with pytest.raises(TypeError, match="ProblemKind"):
        PlannerEntry(factories={UNICYCLE_SINGLE: built_by(UNICYCLE_SINGLE), 3: built_by(UNICYCLE_GAME)})


def test_kinds_follow_problem_kind_order_whatever_the_declaration_order():
    entry = PlannerEntry(factories={BICYCLE_ROAD: built_by(BICYCLE_ROAD), UNICYCLE_SINGLE: built_by(UNICYCLE_SINGLE)})
    assert entry.kinds == (UNICYCLE_SINGLE, BICYCLE_ROAD)


def test_a_module_attr_factory_is_imported_on_first_use_only(tmp_path, monkeypatch):
    (tmp_path / "lazy_fake_planner.py").write_text(
        textwrap.dedent(
            """
            IMPORTS = [1]

            def make(spec, **options):
                return ("built", spec, options)
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "lazy_fake_planner", raising=False)
    entry = PlannerEntry(factories={UNICYCLE_SINGLE: "lazy_fake_planner:make"})
    assert entry.kinds == (UNICYCLE_SINGLE,)
    assert "lazy_fake_planner" not in sys.modules
    factory = entry.factory(UNICYCLE_SINGLE)
    module = sys.modules["lazy_fake_planner"]
    assert factory is module.make
    assert factory("spec", x=1) == ("built", "spec", {"x": 1})
    module.IMPORTS.append(2)
    assert entry.factory(UNICYCLE_SINGLE) is factory and sys.modules["lazy_fake_planner"] is module
    assert module.IMPORTS == [1, 2]  # not imported again
    monkeypatch.delitem(sys.modules, "lazy_fake_planner")
    with pytest.raises(AttributeError, match="nope"):
        PlannerEntry(factories={UNICYCLE_SINGLE: "lazy_fake_planner:nope"}).factory(UNICYCLE_SINGLE)


def test_an_entry_point_that_names_something_else_is_refused(fake_registry):
    fake_registry({"odd": object()})
    with pytest.raises(TypeError, match="planner 'odd': its entry point must name a PlannerEntry, got object"):
        planner_entry("odd")


def test_listing_the_planners_imports_none_of_their_numerical_code():
    script = textwrap.dedent(
        """
        import contextlib, io, sys
        from pa_compare import cli
        with contextlib.redirect_stdout(io.StringIO()):
            assert cli.main(["list", "--json"]) == 0
        heavy = ("numba", "casadi", "cvxpy", "rerun", "matplotlib")
        loaded = [m for m in sys.modules if m.split(".")[0] in heavy or m.endswith((".planner", "_planner"))]
        print(loaded)
        assert "planners.mppi" in sys.modules  # the entries were read
        assert not loaded, loaded
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


# --- planners_for, check_planners_solve -----------------------------------------------------------

SINGLE_ONLY = PlannerEntry(factories={UNICYCLE_SINGLE: built_by(UNICYCLE_SINGLE)})
ROAD_ONLY = PlannerEntry(factories={BICYCLE_ROAD: built_by(BICYCLE_ROAD)})
EVERY_KIND = PlannerEntry(factories={kind: built_by(kind) for kind in ProblemKind})


def test_planners_for_names_the_planners_declaring_the_kind_sorted(fake_registry):
    fake_registry({"zeta": EVERY_KIND, "single": SINGLE_ONLY, "alpha_road": ROAD_ONLY})
    assert planners_for(UNICYCLE_SINGLE) == ["single", "zeta"]
    assert planners_for(UNICYCLE_GAME) == ["zeta"]
    assert planners_for(BICYCLE_ROAD) == ["alpha_road", "zeta"]


def test_the_installed_mppi_solves_every_kind_and_legibility_no_road():
    for kind in ProblemKind:
        assert "mppi" in planners_for(kind)
    assert {"casadi_mpc", "convex_qp"} <= set(planners_for(BICYCLE_ROAD))  # issue 12
    assert "legibility" in planners_for(UNICYCLE_SINGLE)
    assert "legibility" not in planners_for(BICYCLE_ROAD)


def test_a_refusal_names_the_refused_planners_the_problem_and_the_planners_that_can(fake_registry):
    fake_registry({"zeta": EVERY_KIND, "single": SINGLE_ONLY, "alpha_road": ROAD_ONLY})
    check_planners_solve(["zeta", "alpha_road"], BICYCLE_ROAD)
    with pytest.raises(UnsupportedPlannerError) as refused:
        check_planners_solve(["zeta", "single", "alpha_road"], UNICYCLE_GAME, "the swapping scenario 'swap-sym'")
    assert str(refused.value) == (
        "planner(s) single, alpha_road cannot solve the swapping scenario 'swap-sym' (unicycle_game); "
        "planners that can: zeta"
    )
    with pytest.raises(
        UnsupportedPlannerError,
        match=r"cannot solve bicycle_road \(bicycle_road\); planners that can: alpha_road, zeta$",
    ):
        check_planners_solve(["single"], BICYCLE_ROAD)
    with pytest.raises(KeyError, match="unknown planner"):
        check_planners_solve(["zeta", "nope"], BICYCLE_ROAD)


def test_a_refusal_says_when_no_installed_planner_can(fake_registry):
    fake_registry({"single": SINGLE_ONLY})
    with pytest.raises(UnsupportedPlannerError, match=r"planners that can: \(none installed\)"):
        check_planners_solve(["single"], BICYCLE_ROAD)


def test_a_fake_road_only_planner_next_to_the_real_ones_is_accepted_for_roads_only(fake_registry):
    fake_registry({"road_only": ROAD_ONLY}, keep_real=True)
    check_planners_solve(["road_only", "mppi"], BICYCLE_ROAD)
    assert "road_only" in planners_for(BICYCLE_ROAD)
    for kind in (UNICYCLE_SINGLE, UNICYCLE_GAME):
        with pytest.raises(UnsupportedPlannerError, match=r"planner\(s\) road_only cannot solve") as refused:
            check_planners_solve(["mppi", "road_only"], kind)
        able = str(refused.value).split("planners that can: ")[1]
        assert "mppi" in able.split(", ") and "road_only" not in able


def test_the_cli_lists_and_refuses_a_fake_road_only_planner(fake_registry, tmp_path, monkeypatch, capsys):
    fake_registry({"road_only": ROAD_ONLY}, keep_real=True)
    assert cli.main(["list", "--json"]) == 0
    planners = {planner["name"]: planner["families"] for planner in json.loads(capsys.readouterr().out)["planners"]}
    assert planners["road_only"] == ["road"]

    def no_run(self, request):
        raise AssertionError(f"{self.name} ran")

    monkeypatch.setattr(Family, "run", no_run)
    out = tmp_path / "out"
    assert cli.main(["run", "single-agent", "--planners", "road_only", "--out", str(out)]) == 2
    assert "planner(s) road_only cannot solve the single_agent scenario" in capsys.readouterr().err
    assert not out.exists()


# --- make_planner ---------------------------------------------------------------------------------


def test_make_planner_builds_with_the_factory_of_the_specs_kind(fake_registry):
    fake_registry({"every": EVERY_KIND, "single": SINGLE_ONLY})
    default = PlannerSpec(cost=CostConfig())
    assert default.kind is UNICYCLE_SINGLE
    assert make_planner("every", default, num_samples=7) == (UNICYCLE_SINGLE, default, {"num_samples": 7})
    game = PlannerSpec(cost=CostConfig(), kind=UNICYCLE_GAME)
    assert make_planner("every", game) == (UNICYCLE_GAME, game, {})
    road = RoadPlannerSpec(cost=RoadCostConfig())
    assert road.kind is BICYCLE_ROAD
    assert make_planner("every", road) == (BICYCLE_ROAD, road, {})
    assert make_planner("single", default) == (UNICYCLE_SINGLE, default, {})
    for spec in (game, road):
        with pytest.raises(UnsupportedPlannerError, match=f"single cannot solve {spec.kind.value}"):
            make_planner("single", spec)
    with pytest.raises(KeyError, match="valid planners: every, single"):
        make_planner("nope", default)


def test_a_unicycle_spec_refuses_the_road_kind():
    with pytest.raises(ValueError, match="unicycle_single or unicycle_game"):
        PlannerSpec(cost=CostConfig(), kind=BICYCLE_ROAD)


# --- the CLI on the installed planners ------------------------------------------------------------


def test_list_json_matches_the_planner_entries_and_the_family_registry(capsys):
    assert cli.main(["list", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert set(listing) == {"scenarios", "planners"}
    names = [planner["name"] for planner in listing["planners"]]
    assert names == sorted(registry.available_planners()) and "mppi" in names
    by_name = {family.name: family for family in FAMILIES}
    for planner in listing["planners"]:
        kinds = planner_entry(planner["name"]).kinds
        assert planner["families"] == [family.name for family in FAMILIES if family.problem_kind in kinds]
        assert {by_name[name].problem_kind for name in planner["families"]} == set(kinds)
    listed = [(scenario["name"], scenario["family"]) for scenario in listing["scenarios"]]
    assert listed == [(name, family.name) for family in FAMILIES for name in family.scenarios]
    for scenario in listing["scenarios"]:
        assert family_of(scenario["name"]).name == scenario["family"]
        assert scenario["description"] == by_name[scenario["family"]].scenarios[scenario["name"]]


def test_a_planner_that_cannot_solve_the_scenario_is_refused_before_any_run(tmp_path, monkeypatch, capsys):
    def no_run(self, request):
        raise AssertionError(f"{self.name} ran")

    monkeypatch.setattr(Family, "run", no_run)
    out = tmp_path / "out"
    assert cli.main(["run", "t-junction", "--planners", "legibility", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "legibility" in lines[0] and "t-junction" in lines[0]
    assert "mppi" in lines[0].split("planners that can: ")[1].split(", ")
    assert captured.out == ""
    assert list(tmp_path.iterdir()) == []


def test_an_unknown_scenario_exits_2_listing_the_valid_ones(capsys):
    assert cli.main(["run", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'nope'" in err
    valid = err.split("valid scenarios: ")[1].strip().split(", ")
    assert valid == [name for family in FAMILIES for name in family.scenarios]
