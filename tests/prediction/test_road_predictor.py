"""The rule-based road predictor: properties that hold for every state, and its conflict points.

Oracles: the mode covariance's closed form (``along = a + b t``, ``across = c + e t`` in the path
frame); moment matching of a two-component mixture written as ``sum w_i (S_i + m_i m_i^T) - m m^T``;
the sigmoid convention and arrival times from a fine numerical integration of the go profile; the
mirror symmetry of a symmetric crossing; constant-deceleration kinematics of the yield mode; the
car-following gap; a brute-force search for the first close approach of two paths.
"""

import math

import numpy as np
import pytest

from pa_compare.core.roads import Polyline
from pa_compare.costs.road import ReferencePath
from pa_compare.families.road.closed_loop import make_road_predictor
from pa_compare.families.road.scenario import make_road_scenario
from pa_compare.prediction.road import RoadPredictorConfig, RuleBasedRoadPredictor, _sigmoid, find_conflicts

CONFIG = RoadPredictorConfig()
LENGTH_M = 4.5
HORIZON, DT = 20, 0.1


def state_on(reference: ReferencePath, s: float, speed: float, lateral: float = 0.0) -> np.ndarray:
    position, heading = reference.path.pose_at(np.array(s))
    normal = np.array([-math.sin(heading), math.cos(heading)])
    return np.array([*(position + lateral * normal), float(heading), speed, 0.0])


def random_joint_states(rng, scenario, count: int, lateral_std_m: float = 0.3):
    """Joint states on the scenario's paths, between the starts and well past the conflict point."""
    for _ in range(count):
        yield np.array(
            [
                state_on(reference, rng.uniform(20.0, 110.0), rng.uniform(0.0, 12.0), rng.normal(0.0, lateral_std_m))
                for reference in scenario.references
            ]
        )


def mode_covariance(heading: float, t: float) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    rotation = np.array([[c, -s], [s, c]])
    along = CONFIG.along_std_m + CONFIG.along_std_growth_mps * t
    across = CONFIG.across_std_m + CONFIG.across_std_growth_mps * t
    return rotation @ np.diag([along**2, across**2]) @ rotation.T


@pytest.mark.parametrize("name", ["t-junction", "lane-merge"])
def test_merged_prediction_is_the_moment_matched_mixture_of_the_modes(name):
    scenario = make_road_scenario(name)
    predictor = make_road_predictor(scenario)
    times = DT * np.arange(1, HORIZON + 1)
    rng = np.random.default_rng(0)
    for joint in random_joint_states(rng, scenario, 30, lateral_std_m=0.0):  # mode means on the path
        out = predictor.predict(joint)
        for i, reference in enumerate(scenario.references):
            w = out.go_weights[i]
            go, stop = out.mode_means[i]
            merged = out.means[i]
            # The merged mean is the w : 1 - w point between the two mode means.
            np.testing.assert_allclose(merged, w * go + (1 - w) * stop, atol=1e-12)
            for k in range(HORIZON):
                covariances = []
                for mean in (go[k], stop[k]):  # each mode's covariance, rotated to the path's heading there
                    s, _ = reference.path.project(mean)
                    _, heading = reference.path.pose_at(s)
                    covariances.append(mode_covariance(float(heading), times[k]))
                second_moment = w * (covariances[0] + np.outer(go[k], go[k])) + (1 - w) * (
                    covariances[1] + np.outer(stop[k], stop[k])
                )
                expected = second_moment - np.outer(merged[k], merged[k])
                np.testing.assert_allclose(out.covariances[i, k], expected, atol=1e-8)


@pytest.mark.parametrize("name", ["t-junction", "lane-merge"])
def test_covariance_grows_along_the_horizon(name):
    scenario = make_road_scenario(name)
    predictor = make_road_predictor(scenario)
    rng = np.random.default_rng(1)
    across = CONFIG.across_std_m + CONFIG.across_std_growth_mps * DT * np.arange(1, HORIZON + 1)
    for joint in random_joint_states(rng, scenario, 40):
        covariances = predictor.predict(joint).covariances  # (N, H, 2, 2)
        eigenvalues = np.linalg.eigvalsh(covariances)  # ascending
        # The ellipse's long axis, its area and its trace grow at every step. Its short axis is bounded
        # below by the across-path std, which grows; in a bend it need not grow itself (the two modes'
        # ellipses point in different directions, and their mixture's short axis turns with them).
        assert np.all(np.diff(eigenvalues[..., 1], axis=1) > 0)
        assert np.all(np.diff(np.linalg.det(covariances), axis=1) > 0)
        assert np.all(np.diff(np.trace(covariances, axis1=-2, axis2=-1), axis=1) > 0)
        assert np.all(eigenvalues[..., 0] >= across**2 * (1 - 1e-12))


def arrival_time_by_search(s: float, v: float, target_s: float, step_s: float = 1e-5) -> float:
    """Seconds until the go profile (speed ramps toward go_speed at go_acceleration, then holds) covers
    ``target_s - s``: its distance evaluated on a fine time grid, searched for the first crossing."""
    go, rate = CONFIG.go_speed_mps, CONFIG.go_acceleration_mps2 * np.sign(CONFIG.go_speed_mps - v)
    ramp = abs(go - v) / CONFIG.go_acceleration_mps2
    t = np.arange(0.0, 30.0, step_s)
    ramping = np.minimum(t, ramp)
    distance = v * ramping + 0.5 * rate * ramping**2 + go * np.maximum(t - ramp, 0.0)
    return float(t[np.argmax(distance >= target_s - s)])


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def test_go_weights_follow_the_arrival_times_and_the_priority_bias_within_their_clip():
    scenario = make_road_scenario("t-junction")
    predictor = make_road_predictor(scenario)
    (conflict,) = predictor.conflicts
    rng = np.random.default_rng(2)
    for _ in range(15):
        s = [rng.uniform(20.0, conflict.first_s_m - 1.0), rng.uniform(20.0, conflict.second_s_m - 1.0)]
        v = rng.uniform(0.5, 12.0, 2)  # above the go speed too: the go profile then slows down
        joint = np.array([state_on(scenario.references[i], s[i], v[i]) for i in range(2)])
        weights = predictor.predict(joint).go_weights
        t_main = arrival_time_by_search(s[0], v[0], conflict.first_s_m)
        t_minor = arrival_time_by_search(s[1], v[1], conflict.second_s_m)
        expected = sigmoid((t_minor - t_main) / CONFIG.arrival_scale_s + CONFIG.priority_bias)
        expected = np.clip([expected, 1.0 - expected], CONFIG.min_go_weight, CONFIG.max_go_weight)
        np.testing.assert_allclose(weights, expected, atol=1e-5)  # the search's time step, 1e-5 s
        assert np.all((weights >= CONFIG.min_go_weight) & (weights <= CONFIG.max_go_weight))
    # Far apart in time: the weights sit on the clip.
    joint = np.array(
        [state_on(scenario.references[0], conflict.first_s_m - 2.0, 8.0), state_on(scenario.references[1], 5.0, 0.0)]
    )
    np.testing.assert_allclose(predictor.predict(joint).go_weights, [CONFIG.max_go_weight, CONFIG.min_go_weight])


def crossing_references() -> tuple[ReferencePath, ReferencePath]:
    """Two straight paths crossing at right angles at the origin, mirror images in the line y = x."""
    s = np.arange(0.0, 100.5, 0.5) - 50.0
    room = np.full(len(s), 1.75)
    along_x = ReferencePath(Polyline(np.stack((s, np.zeros_like(s)), axis=1)), room, room, 0.5)
    along_y = ReferencePath(Polyline(np.stack((np.zeros_like(s), s), axis=1)), room, room, 0.5)
    return along_x, along_y


def test_swapping_who_has_priority_mirrors_the_weights():
    references = crossing_references()
    first = RuleBasedRoadPredictor(references, [True, False], LENGTH_M, HORIZON, DT)
    second = RuleBasedRoadPredictor(references, [False, True], LENGTH_M, HORIZON, DT)
    rng = np.random.default_rng(3)
    mirrored = 0
    for _ in range(40):
        s, v = rng.uniform(5.0, 48.0, 2), rng.uniform(0.0, 10.0, 2)
        joint = np.array([state_on(references[0], s[0], v[0]), state_on(references[1], s[1], v[1])])
        swapped = np.array([state_on(references[0], s[1], v[1]), state_on(references[1], s[0], v[0])])
        a, b = first.predict(joint), second.predict(swapped)
        np.testing.assert_allclose(b.go_weights, a.go_weights[::-1], atol=1e-12)
        # The whole prediction is the mirror image (x, y) -> (y, x) with the vehicles exchanged.
        np.testing.assert_allclose(b.means[::-1], a.means[..., ::-1], atol=1e-9)
        mirrored += not np.allclose(a.go_weights, [1.0, 1.0])
    assert mirrored > 20
    # Equal arrival: the vehicle with priority gets sigmoid(+bias), the other sigmoid(-bias).
    joint = np.array([state_on(references[0], 30.0, 5.0), state_on(references[1], 30.0, 5.0)])
    np.testing.assert_allclose(first.predict(joint).go_weights, [sigmoid(0.5), sigmoid(-0.5)], atol=1e-12)
    np.testing.assert_allclose(second.predict(joint).go_weights, [sigmoid(-0.5), sigmoid(0.5)], atol=1e-12)


@pytest.mark.parametrize("name", ["t-junction", "lane-merge"])
def test_once_a_vehicle_has_passed_the_conflict_point_both_go(name):
    scenario = make_road_scenario(name)
    predictor = make_road_predictor(scenario)
    (conflict,) = predictor.conflicts
    for passer, passed_s in ((0, conflict.first_s_m), (1, conflict.second_s_m)):
        other = 1 - passer
        other_s = (conflict.second_s_m, conflict.first_s_m)[passer] - 15.0
        for margin, resolved in ((LENGTH_M + 0.2, True), (LENGTH_M - 0.2, False)):
            joint = np.empty((2, 5))
            joint[passer] = state_on(scenario.references[passer], passed_s + margin, 6.0)
            joint[other] = state_on(scenario.references[other], other_s, 6.0)
            out = predictor.predict(joint)
            if resolved:
                np.testing.assert_array_equal(out.go_weights, [1.0, 1.0])
                np.testing.assert_allclose(out.mode_means[:, 0], out.mode_means[:, 1])  # no yield mode left
            else:
                assert np.all(out.go_weights < 1.0)


def yield_arcs(predictor, reference, joint, vehicle) -> np.ndarray:
    """``(H,)`` the yield mode's arc lengths of ``vehicle`` (its mean lies on the path for d = 0)."""
    s, d = reference.path.project(predictor.predict(joint).mode_means[vehicle, 1])
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    return s


def test_the_yield_mode_stops_at_the_stop_line_when_the_braking_allows_it():
    scenario = make_road_scenario("t-junction")
    predictor = make_road_predictor(scenario)
    (conflict,) = predictor.conflicts
    stop_s = conflict.second_s_m - CONFIG.stop_line_m
    main = state_on(scenario.references[0], 20.0, 6.0)  # far from the conflict: minor's yield mode is unresolved
    # Discrete constant deceleration covers v_last dt / 2 >= v_last^2 / (2 b) in its last (partial) step.
    overshoot = CONFIG.max_braking_mps2 * DT**2 / 8
    # Braking v^2 / (2 gap) <= 3 m/s^2 and stopped within the 2 s horizon (2 gap / v <= 2 s); the last
    # one stops within a step, not on a step boundary.
    for v, gap in ((4.0, 3.0), (5.0, 4.5), (2.0, 1.0), (3.0, 2.5)):
        minor = state_on(scenario.references[1], stop_s - gap, v)
        arcs = yield_arcs(predictor, scenario.references[1], np.array([main, minor]), 1)
        assert stop_s - 1e-9 <= arcs[-1] <= stop_s + overshoot
        mean_speeds = np.diff(np.concatenate(([stop_s - gap], arcs))) / DT  # per step
        assert mean_speeds[0] < v and mean_speeds[-1] == pytest.approx(0.0, abs=1e-9)
        assert np.all(np.diff(mean_speeds) <= 1e-9)
        assert np.all(-np.diff(mean_speeds) <= v**2 / (2 * gap) * DT + 1e-9)  # never harder than needed
    # Too close to stop: it brakes at the limit and passes the line, covering v t - b t^2 / 2 until it stands.
    v, gap = 8.0, 4.0
    minor = state_on(scenario.references[1], stop_s - gap, v)
    arcs = yield_arcs(predictor, scenario.references[1], np.array([main, minor]), 1)
    stopping = v**2 / (2 * CONFIG.max_braking_mps2)
    t = DT * np.arange(1, HORIZON + 1)
    expected = (
        stop_s - gap + np.where(t < v / CONFIG.max_braking_mps2, v * t - 0.5 * CONFIG.max_braking_mps2 * t**2, stopping)
    )
    np.testing.assert_allclose(arcs, expected, atol=overshoot + 1e-9)
    assert arcs[-1] > stop_s


def test_car_following_keeps_the_gap_once_the_merge_is_resolved():
    scenario = make_road_scenario("lane-merge")
    predictor = make_road_predictor(scenario)
    (conflict,) = predictor.conflicts
    assert conflict.shared_downstream
    main_ref, merging_ref = scenario.references
    rng = np.random.default_rng(4)
    bound = 0
    for _ in range(40):
        lead = rng.uniform(LENGTH_M + 0.5, 20.0)  # main is past the merge point: the merge is resolved
        behind = rng.uniform(-12.0, min(LENGTH_M, lead - 0.5))  # merging behind it, before or just past its merge point
        v_main, v_merging = rng.uniform(0.0, 8.0), rng.uniform(2.0, 12.0)
        joint = np.array(
            [
                state_on(main_ref, conflict.first_s_m + lead, v_main),
                state_on(merging_ref, conflict.second_s_m + behind, v_merging),
            ]
        )
        out = predictor.predict(joint)
        np.testing.assert_array_equal(out.go_weights, [1.0, 1.0])
        leader_s, _ = main_ref.path.project(out.mode_means[0, 0])
        follower_s, _ = merging_ref.path.project(out.mode_means[1, 0])
        # Downstream coordinates (past each path's merge point), comparable between the two paths.
        gap = (leader_s - conflict.first_s_m) - (follower_s - conflict.second_s_m)
        # The follower's speed at the end of every step, from s_k - s_{k-1} = (v_{k-1} + v_k) dt / 2.
        steps = np.diff(np.concatenate(([conflict.second_s_m + behind], follower_s)))
        speeds = [v_merging]
        for step in steps:
            speeds.append(2.0 * step / DT - speeds[-1])
        speeds = np.array(speeds[1:])
        assert np.all(speeds >= -1e-9)  # never predicted to reverse
        assert np.all(np.diff(np.concatenate(([v_merging], speeds))) <= CONFIG.go_acceleration_mps2 * DT + 1e-9)
        assert np.all(speeds <= max(v_merging, CONFIG.go_speed_mps) + 1e-9)
        required = CONFIG.min_gap_m + LENGTH_M + CONFIG.time_headway_s * speeds
        # The gap holds at every step, except where the follower starts too close and stands within a step.
        assert np.all((gap >= required - 1e-9) | (np.abs(speeds) < 1e-9))
        free = predictor._go_profile(conflict.second_s_m + behind, v_merging)
        bound += not np.allclose(follower_s, free)
    assert bound > 10  # the cap was active in many of these cases


@pytest.mark.parametrize("name", ["t-junction", "lane-merge"])
def test_conflict_points_lie_on_both_paths_and_are_the_first_close_approach(name):
    scenario = make_road_scenario(name)
    references = scenario.references
    (conflict,) = find_conflicts(references, CONFIG.conflict_distance_m)
    path_i, path_j = references[conflict.first].path, references[conflict.second].path
    point_i, _ = path_i.pose_at(np.array(conflict.first_s_m))
    point_j, _ = path_j.pose_at(np.array(conflict.second_s_m))
    assert path_j.distance(point_i) < CONFIG.conflict_distance_m
    assert np.linalg.norm(point_i - point_j) < CONFIG.conflict_distance_m
    assert float(path_i.distance(point_j)) < CONFIG.conflict_distance_m
    # Brute force: no point of path i before it (every 1 cm) comes that close to path j.
    earlier, _ = path_i.pose_at(np.arange(0.0, conflict.first_s_m - path_i.arc_lengths[1], 0.01))
    assert np.all(path_j.distance(earlier) >= CONFIG.conflict_distance_m - 1e-9)
    assert conflict.shared_downstream == (name == "lane-merge")
    # Both vehicles' goals lie beyond it.
    assert conflict.first_s_m < scenario.goal_progress_m[conflict.first]
    assert conflict.second_s_m < scenario.goal_progress_m[conflict.second]


def test_paths_that_never_meet_have_no_conflict():
    s = np.arange(0.0, 50.0, 0.5)
    room = np.full(len(s), 1.75)
    a = ReferencePath(Polyline(np.stack((s, np.zeros_like(s)), axis=1)), room, room, 0.5)
    b = ReferencePath(Polyline(np.stack((s, np.full_like(s, 3.5)), axis=1)), room, room, 0.5)
    assert find_conflicts((a, b), 0.5) == ()
    predictor = RuleBasedRoadPredictor((a, b), [True, False], LENGTH_M, HORIZON, DT)
    out = predictor.predict(np.array([state_on(a, 10.0, 5.0), state_on(b, 10.0, 5.0)]))
    np.testing.assert_array_equal(out.go_weights, [1.0, 1.0])


def _conflicts_by_measuring_every_vertex(references, distance_m, horizon_m):
    """The conflict search measured the plain way: every vertex of path i against the whole of path j."""
    found = []
    for i in range(len(references)):
        for j in range(i + 1, len(references)):
            path_i, path_j = references[i].path, references[j].path
            part_j = Polyline(path_j.vertices[path_j.arc_lengths <= horizon_m[j] + 1e-9])
            near = (part_j.distance(path_i.vertices) < distance_m) & (path_i.arc_lengths <= horizon_m[i])
            if near.any():
                index = int(np.argmax(near))
                s_j = float(path_j.project(path_i.vertices[index])[0])
                ahead, _ = path_i.pose_at(np.array(path_i.arc_lengths[index] + 10.0))
                shared = bool(path_j.distance(ahead) < distance_m)
                found.append((i, j, float(path_i.arc_lengths[index]), s_j, shared))
    return found


def test_the_pruned_and_cached_conflict_search_finds_what_measuring_every_vertex_finds():
    # Random wiggly paths, some repeated (recorded traffic shares routes), some far away, some crossing.
    rng = np.random.default_rng(7)
    paths = []
    for _ in range(6):
        start, heading = rng.uniform(-15.0, 15.0, 2), rng.uniform(-math.pi, math.pi)
        turns = np.cumsum(rng.normal(0.0, 0.05, 120))
        steps = 0.8 * np.stack((np.cos(heading + turns), np.sin(heading + turns)), axis=1)
        paths.append(Polyline(start + np.cumsum(steps, axis=0)))
    paths += [paths[0], paths[2], Polyline(paths[1].vertices + [500.0, 0.0])]
    room = lambda path: np.full(len(path.vertices), 1.75)  # noqa: E731
    references = [ReferencePath(path, room(path), room(path), 0.8) for path in paths]
    horizons = rng.uniform(20.0, 100.0, len(references))
    for distance_m, horizon_m in ((2.0, horizons), (4.0, [path.length_m for path in paths])):
        expected = _conflicts_by_measuring_every_vertex(references, distance_m, horizon_m)
        found = find_conflicts(references, distance_m, horizon_m)
        assert [(c.first, c.second, c.first_s_m, c.second_s_m, c.shared_downstream) for c in found] == expected
        assert len(expected) >= 4  # the random paths do meet, so the comparison is not vacuous


def test_the_sigmoid_of_an_absent_vehicles_huge_arrival_gap_is_zero_not_an_overflow():
    # A replayed vehicle parked 10^6 m away before it enters gives arrival-time gaps of ~1e5 s.
    # Oracle: the overflow-free form e^x / (1 + e^x) of the same function for x < 0.
    for value in (-1e5, -745.0, -700.0, -30.0, -0.5):
        assert _sigmoid(value) == pytest.approx(math.exp(value) / (1.0 + math.exp(value)), rel=1e-12, abs=1e-300)
    assert 0.0 <= _sigmoid(-1e5) < 1e-300 and _sigmoid(1e5) == 1.0 and _sigmoid(0.0) == 0.5


def test_bad_input_is_rejected_naming_the_field():
    references = crossing_references()
    predictor = RuleBasedRoadPredictor(references, [True, False], LENGTH_M, HORIZON, DT)
    with pytest.raises(ValueError, match=r"joint_state: expected shape \(2, 5\)"):
        predictor.predict(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="joint_state: contains NaN"):
        predictor.predict(np.full((2, 5), np.nan))
    with pytest.raises(ValueError, match="has_priority: expected one flag per vehicle"):
        RuleBasedRoadPredictor(references, [True], LENGTH_M, HORIZON, DT)
    with pytest.raises(ValueError, match="min_go_weight, max_go_weight"):
        RoadPredictorConfig(min_go_weight=0.9, max_go_weight=0.1)
    with pytest.raises(ValueError, match="stop_line_m"):
        RoadPredictorConfig(stop_line_m=-1.0)
