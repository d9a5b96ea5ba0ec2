"""The compiled Frenet projection against the numpy original in the core: identical numbers."""

import numpy as np

from pa_compare.compiled.projection import project_points, project_window
from pa_compare.core.roads import Polyline


def _bent_path(rng: np.random.Generator) -> Polyline:
    headings = np.cumsum(rng.uniform(-0.4, 0.4, size=40))
    steps = rng.uniform(0.3, 1.2, size=(40, 1)) * np.stack((np.cos(headings), np.sin(headings)), axis=1)
    return Polyline(np.vstack(([0.0, 0.0], np.cumsum(steps, axis=0))))


def test_numpy_and_compiled_global_projections_agree_to_the_bit():
    rng = np.random.default_rng(7)
    for _ in range(5):
        path = _bent_path(rng)
        points = rng.uniform(-5.0, 30.0, size=(500, 2))
        s, d = path.project(points)
        s_compiled, d_compiled = np.empty(len(points)), np.empty(len(points))
        project_points(points, path.vertices, path.arc_lengths, s_compiled, d_compiled)
        np.testing.assert_array_equal(s, s_compiled)
        np.testing.assert_array_equal(d, d_compiled)


def test_projection_of_points_on_a_straight_path_is_their_coordinates_beyond_both_ends():
    path = Polyline(np.array([[0.0, 0.0], [4.0, 0.0], [10.0, 0.0]]))
    points = np.array([[-3.0, 1.5], [2.0, -0.5], [7.0, 2.0], [14.0, -1.0]])
    s, d = path.project(points)
    np.testing.assert_allclose(s, points[:, 0])
    np.testing.assert_allclose(d, points[:, 1])
    for point, expected_s, expected_d in zip(points, s, d):
        window_s, window_d, _ = project_window(point[0], point[1], path.vertices, path.arc_lengths, 0, 1)
        assert (window_s, window_d) == (expected_s, expected_d)
