"""Hand-built single-agent episode logs, shared by the metric tests of the single-agent family and
of the legibility baseline (importable from every test folder: ``tests/conftest.py`` puts this folder
on ``sys.path``)."""

import numpy as np

from pa_compare.core.types import EpisodeLog


def make_log(states, controls, plan_states, beliefs, reached=True, dt=0.2):
    steps = controls.shape[0]
    horizon = plan_states.shape[1] - 1
    return EpisodeLog(
        dt_s=dt,
        goals=np.array([[20.0, 10.0], [20.0, -10.0]]),
        goal_names=("A", "B"),
        true_goal_index=1,
        states=states,
        controls=controls,
        plan_states=plan_states,
        plan_costs=np.zeros(steps),
        plan_statuses=("ok",) * steps,
        solve_times_s=np.full(steps, 1e-3),
        rollouts=np.zeros((steps, 0, horizon + 1, 3)),
        rollout_weights=np.zeros((steps, 0)),
        prediction_weights=np.full((steps, horizon, 2), 0.5),
        prediction_means=np.zeros((steps, horizon, 2, 2)),
        prediction_covariances=np.tile(np.eye(2), (steps, horizon, 2, 1, 1)),
        beliefs=beliefs,
        reached_goal=reached,
    )
