"""CommonRoad XML import/export (``pa_compare.families.road.commonroad``; needs the ``commonroad`` extra).

Oracles: the built-in scenarios (``make_road_scenario``), built in code independently of any file; the
hand-written ``minimal.xml``, whose routes and progress values follow from its coordinates by hand; the
CommonRoad XSD (validated here with lxml, not through the module); and identity for round trips.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from lxml import etree  # noqa: E402  (commonroad-io depends on lxml)

from pa_compare.core.roads import RoadError  # noqa: E402
from pa_compare.families.road.commonroad import (
    CommonRoadError,
    EgoPlacementError,
    _priorities,
    export_commonroad,
    load_commonroad,
)
from pa_compare.families.road.scenario import ROAD_SCENARIOS, RoadScenario, make_road_scenario  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "data" / "commonroad"
MINIMAL = DATA / "minimal.xml"
REGENERATE = "tests/data/commonroad/README.md says how to regenerate the shipped files"
VERTEX_TOL_M = 1e-6  # files hold 6 decimals
PROGRESS_TOL_M = 1e-5


def assert_same_scenario(loaded: RoadScenario, expected: RoadScenario) -> None:
    """Field by field: timing, lanes (vertices, links), vehicles (route, start, goal, priority, name)."""
    assert loaded.name == expected.name
    assert loaded.dt_s == pytest.approx(expected.dt_s)
    assert loaded.max_time_s == pytest.approx(expected.max_time_s)
    assert loaded.num_steps == expected.num_steps
    assert loaded.network.lane_ids == expected.network.lane_ids
    for got, want in zip(loaded.network.lanes, expected.network.lanes):
        np.testing.assert_allclose(got.left, want.left, atol=VERTEX_TOL_M, rtol=0, err_msg=f"lane {want.lane_id}")
        np.testing.assert_allclose(got.right, want.right, atol=VERTEX_TOL_M, rtol=0, err_msg=f"lane {want.lane_id}")
        assert got.successors == want.successors, f"lane {want.lane_id}"
        assert got.predecessors == want.predecessors, f"lane {want.lane_id}"
    assert loaded.vehicle_names == expected.vehicle_names
    for got, want in zip(loaded.vehicles, expected.vehicles):
        assert got.route == want.route, want.name
        assert got.start_progress_m == pytest.approx(want.start_progress_m, abs=PROGRESS_TOL_M), want.name
        assert got.goal_progress_m == pytest.approx(want.goal_progress_m, abs=PROGRESS_TOL_M), want.name
        assert got.start_speed_mps == pytest.approx(want.start_speed_mps, abs=1e-9), want.name
        assert got.has_priority == want.has_priority, want.name
    np.testing.assert_allclose(loaded.nominal_states(), expected.nominal_states(), atol=PROGRESS_TOL_M, rtol=0)


def without_date(document: bytes) -> bytes:
    return re.sub(rb' date="[0-9-]+"', b"", document)


# --- the shipped files and round trips --------------------------------------------------------------


@pytest.mark.parametrize("name", ROAD_SCENARIOS)
def test_shipped_file_loads_as_the_built_in_scenario(name):
    assert_same_scenario(load_commonroad(DATA / f"{name}.xml"), make_road_scenario(name))


@pytest.mark.parametrize("name", ROAD_SCENARIOS)
def test_shipped_file_is_what_the_exporter_writes_today(name, tmp_path):
    written = export_commonroad(make_road_scenario(name), tmp_path / f"{name}.xml")
    assert without_date(written.read_bytes()) == without_date((DATA / f"{name}.xml").read_bytes()), REGENERATE


@pytest.mark.parametrize("name", ROAD_SCENARIOS)
def test_export_load_export_is_a_fixed_point(name, tmp_path):
    first = export_commonroad(make_road_scenario(name), tmp_path / "first.xml")
    second = export_commonroad(load_commonroad(first, name=name), tmp_path / "second.xml")
    assert without_date(second.read_bytes()) == without_date(first.read_bytes())


@pytest.mark.parametrize("name", ROAD_SCENARIOS)
def test_export_writes_schema_valid_xml_not_protobuf(name, tmp_path):
    import commonroad

    path = export_commonroad(make_road_scenario(name), tmp_path / "out.xml")
    xsd = Path(commonroad.__file__).parent / "common" / "xml_definition_files" / "XML_commonRoad_XSD.xsd"
    schema = etree.XMLSchema(etree.parse(str(xsd)))
    document = etree.parse(str(path))
    assert schema.validate(document), schema.error_log
    assert document.getroot().get("commonRoadVersion") == "2020a"
    assert len(document.getroot().findall("planningProblem")) == len(make_road_scenario(name).vehicles)


def test_round_trip_keeps_modified_vehicles_timing_and_priorities(tmp_path):
    base = make_road_scenario("t-junction")
    main, minor = base.vehicles
    vehicles = (
        dataclasses.replace(
            main,
            name="east_car",
            start_progress_m=72.25,
            start_speed_mps=3.5,
            goal_progress_m=130.0,
            has_priority=False,
        ),
        dataclasses.replace(
            minor, name="turner", start_progress_m=40.0, start_speed_mps=0.0, goal_progress_m=66.5, has_priority=True
        ),
    )
    scenario = dataclasses.replace(base, name="variant", vehicles=vehicles, dt_s=0.05, max_time_s=9.0)
    assert_same_scenario(load_commonroad(export_commonroad(scenario, tmp_path / "variant.xml")), scenario)


@pytest.mark.parametrize("flags", [(True, True), (False, False)])
def test_round_trip_of_equal_priorities(flags, tmp_path):
    base = make_road_scenario("lane-merge")
    vehicles = tuple(dataclasses.replace(v, has_priority=f) for v, f in zip(base.vehicles, flags))
    scenario = dataclasses.replace(base, vehicles=vehicles)
    loaded = load_commonroad(export_commonroad(scenario, tmp_path / "lane-merge.xml"))
    assert tuple(v.has_priority for v in loaded.vehicles) == flags


def test_overrides_apply_and_unknown_ones_list_the_valid_fields():
    loaded = load_commonroad(DATA / "t-junction.xml", name="renamed", max_time_s=4.0, horizon_steps=12)
    assert (loaded.name, loaded.max_time_s, loaded.horizon_steps) == ("renamed", 4.0, 12)
    assert loaded.source == str(DATA / "t-junction.xml")
    with pytest.raises(TypeError, match=r"horizon_step\b.*valid: .*horizon_steps"):
        load_commonroad(DATA / "t-junction.xml", horizon_step=12)


# --- a file we did not write ------------------------------------------------------------------------


def test_hand_written_minimal_file_loads():
    scenario = load_commonroad(MINIMAL)
    assert scenario.name == "minimal"
    assert scenario.dt_s == pytest.approx(0.1)
    assert scenario.max_time_s == pytest.approx(8.0)  # the latest goal interval ends at step 80
    assert scenario.network.lane_ids == (1, 2, 3)
    first, second = scenario.vehicles
    # Problem 10: starts at x = 10 on lanelet 1 (its 0.3 m lateral offset is dropped); its goal is lanelet 2,
    # whose centre (75, 0) lies 75 m along the route 1 -> 2; the yield sign on lanelet 2 makes it yield.
    assert (first.name, first.route, first.has_priority) == ("vehicle_10", (1, 2), False)
    assert first.start_progress_m == pytest.approx(10.0, abs=1e-9)
    assert first.goal_progress_m == pytest.approx(75.0, abs=1e-9)
    assert first.start_speed_mps == 5.0
    # Problem 11: westbound from x = 90 to the circle at x = 20 on lanelet 3; unsigned, facing a yield sign.
    assert (second.name, second.route, second.has_priority) == ("vehicle_11", (3,), True)
    assert second.start_progress_m == pytest.approx(10.0, abs=1e-9)
    assert second.goal_progress_m == pytest.approx(80.0, abs=1e-9)
    np.testing.assert_allclose(scenario.nominal_states()[:, :3], [[10.0, 0.0, 0.0], [90.0, 4.0, np.pi]], atol=1e-9)


def test_priority_default_applies_when_no_sign_settles_it(tmp_path):
    path = tmp_path / "unsigned.xml"
    # The sign on lanelet 2 becomes a "danger spot" warning (101), which says nothing about right of way.
    path.write_text(
        MINIMAL.read_text().replace("<trafficSignID>205</trafficSignID>", "<trafficSignID>101</trafficSignID>")
    )
    assert [v.has_priority for v in load_commonroad(path).vehicles] == [True, True]
    assert [v.has_priority for v in load_commonroad(path, default_priority=False).vehicles] == [False, False]


@pytest.mark.parametrize(
    "kinds, default, expected",
    [
        (["priority", None], True, [True, False]),  # unsigned yields to a signed priority road
        (["yield", None], False, [False, True]),  # unsigned has priority over a signed yield
        ([None, None], True, [True, True]),
        ([None, None], False, [False, False]),
        (["priority", "yield", None], False, [True, False, False]),  # both kinds: unsigned get the default
        (["priority", "yield", None], True, [True, False, True]),
        (["yield", "yield"], True, [False, False]),
    ],
)
def test_priority_rule(kinds, default, expected):
    assert _priorities(kinds, default) == expected


# --- the exporter refuses what would not load back --------------------------------------------------


def test_export_refuses_a_route_that_does_not_start_on_the_start_lane(tmp_path):
    base = make_road_scenario("t-junction")
    main = dataclasses.replace(base.vehicles[0], start_progress_m=120.0, goal_progress_m=145.0)  # lane 1 is 116.5 m
    scenario = dataclasses.replace(base, vehicles=(main, base.vehicles[1]))
    with pytest.raises(ValueError, match=r"vehicle 'main': route \[1, 2, 3\] would load as \[2, 3\]"):
        export_commonroad(scenario, tmp_path / "x.xml")
    assert not (tmp_path / "x.xml").exists()


def test_export_refuses_different_priorities_on_one_start_lane(tmp_path):
    base = make_road_scenario("lane-merge")
    behind = dataclasses.replace(base.vehicles[0], name="behind", start_progress_m=20.0, has_priority=False)
    scenario = dataclasses.replace(base, vehicles=(base.vehicles[0], behind))
    with pytest.raises(ValueError, match=r"vehicles 'main' and 'behind': their routes start on lane 1"):
        export_commonroad(scenario, tmp_path / "x.xml")


# --- bad input: each error names the file and the element -------------------------------------------


def broken(tmp_path, old: str, new: str, name: str = "broken.xml") -> Path:
    text = MINIMAL.read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


def load_error(path: Path) -> str:
    with pytest.raises(CommonRoadError) as caught:
        load_commonroad(path)
    assert isinstance(caught.value, RoadError)
    message = str(caught.value)
    assert message.startswith(str(path)), message
    return message


def test_not_xml(tmp_path):
    path = tmp_path / "scenario.pb"
    path.write_bytes(b"\x0a\x05hello\x12\x03\x08\x96\x01")  # protobuf-like bytes
    assert "not an XML file" in load_error(path)


def test_broken_xml(tmp_path):
    path = tmp_path / "truncated.xml"
    path.write_bytes((DATA / "t-junction.xml").read_bytes()[:3000])
    assert re.search(r"broken XML at line \d+: ", load_error(path))


def test_not_a_commonroad_document(tmp_path):
    path = tmp_path / "other.xml"
    path.write_text("<?xml version='1.0'?><osm version='0.6'><node id='1'/></osm>")
    assert "root element is <osm>" in load_error(path)


def test_wrong_schema_names_the_lanelet(tmp_path):
    path = broken(
        tmp_path,
        "<laneletType>urban</laneletType>\n    <trafficSignRef",
        "<laneletKind>urban</laneletKind>\n    <trafficSignRef",
    )
    message = load_error(path)
    assert "CommonRoad 2020a XML schema" in message and "(in lanelet 2)" in message and "laneletKind" in message


def test_wrong_schema_names_the_planning_problem(tmp_path):
    path = broken(tmp_path, "<velocity><exact>4</exact></velocity>", "")
    message = load_error(path)
    assert "(in planningProblem 11)" in message and "velocity" in message


def test_dangling_reference_names_the_lanelet(tmp_path):
    path = broken(tmp_path, '<successor ref="2"/>', '<successor ref="7"/>')
    message = load_error(path)
    assert "(in lanelet 1)" in message and "7" in message


def test_bounds_of_different_lengths_name_the_lanelet(tmp_path):
    path = broken(
        tmp_path, "<point><x>0</x><y>6</y></point>", "<point><x>50</x><y>6</y></point><point><x>0</x><y>6</y></point>"
    )
    assert "lanelet 3" in load_error(path)


def test_reference_path_that_leaves_the_road(tmp_path):
    # Lanelet 2 still succeeds lanelet 1 but starts 10 m after it ends: the centre line crosses a gap.
    text = MINIMAL.read_text()
    path = tmp_path / "gap.xml"
    lanelet_2 = text[text.index('<lanelet id="2">') : text.index('<lanelet id="3">')]
    path.write_text(text.replace(lanelet_2, lanelet_2.replace("<x>50</x>", "<x>60</x>")))
    message = load_error(path)
    assert "planning problem 10" in message and "reference path leaves the road" in message


def test_vehicle_spawned_off_road(tmp_path):
    path = broken(tmp_path, "<x>90</x><y>4</y>", "<x>90</x><y>9</y>")
    message = load_error(path)
    assert "planning problem 11" in message and "spawned off-road" in message
    # Several planning problems: a vehicle that cannot be placed is a broken file, as before (no skip).
    with pytest.raises(CommonRoadError) as caught:
        load_commonroad(path)
    assert not isinstance(caught.value, EgoPlacementError)


def test_footprint_off_road_on_a_too_narrow_lanelet(tmp_path):
    # Lanelet 3 narrowed to 1 m (y in [2, 3]): the start is on it, but a 1.8 m wide car is not.
    text = MINIMAL.read_text().replace("<point><x>100</x><y>6</y></point>", "<point><x>100</x><y>3</y></point>")
    text = text.replace("<point><x>0</x><y>6</y></point>", "<point><x>0</x><y>3</y></point>")
    text = text.replace("<x>90</x><y>4</y>", "<x>90</x><y>2.5</y>").replace("<x>20</x><y>4</y>", "<x>20</x><y>2.5</y>")
    path = tmp_path / "narrow.xml"
    path.write_text(text)
    message = load_error(path)
    assert "planning problem 11" in message and "spawned off-road: footprint corner" in message


def test_goal_not_reachable_along_successors(tmp_path):
    path = broken(tmp_path, '<lanelet ref="2"/>', '<lanelet ref="3"/>')
    message = load_error(path)
    assert "planning problem 10" in message and "no chain of successors" in message


def test_goal_behind_the_start(tmp_path):
    path = broken(tmp_path, "<x>20</x><y>4</y>", "<x>95</x><y>4</y>")
    message = load_error(path)
    assert "planning problem 11" in message and "does not lie ahead of the start" in message


def test_a_vehicle_name_that_cannot_name_entities_names_the_planning_problem(tmp_path):
    text = (DATA / "lane-merge.xml").read_text()
    assert "pa-compare vehicle: merging" in text
    path = tmp_path / "bad-name.xml"
    path.write_text(text.replace("pa-compare vehicle: merging", "pa-compare vehicle: bad name"))
    message = load_error(path)
    assert "planning problem" in message and "vehicle name 'bad name'" in message


def test_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.xml"):
        load_commonroad(tmp_path / "nothing.xml")


# --- what ``pa-compare run FILE.xml`` will do -------------------------------------------------------


def test_a_loaded_file_runs_as_a_road_episode_after_pickling():
    """The hand-written file, pickled as a sweep passes scenarios to workers, runs through the closed loop:
    the log starts at the scenario's seeded starts, on the file's routes, with the file's priorities."""
    import pickle

    from pa_compare.experiment.sweep import Run
    from pa_compare.families.road.episode import run_road_episode

    scenario = pickle.loads(pickle.dumps(load_commonroad(MINIMAL, max_time_s=0.3)))
    _, log = run_road_episode(Run("minimal", "mppi", 2.5, seed=3, run_index=0), {"minimal": scenario})
    assert log.vehicle_names == ("vehicle_10", "vehicle_11")
    assert log.num_steps == 3
    np.testing.assert_allclose(log.states[0], scenario.initial_states(3))
    np.testing.assert_array_equal(log.has_priority, [False, True])
    np.testing.assert_allclose(log.goal_progress_m, [75.0, 80.0], atol=1e-9)
