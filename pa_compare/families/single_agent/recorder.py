"""Rerun recordings of single-agent episodes.

One ``EpisodeRecorder`` wraps one explicit ``rerun.RecordingStream`` (never the global ``rr.init``
stream, so parallel runs never interleave) and holds any number of *variants*, e.g. one per
``(planner, lambda)``. Each variant lives under its own entity prefix, so one ``.rrd`` file shows
the variants side by side: one 2-D view per variant plus shared time-series views.

Entity layout of one variant ``V`` (e.g. ``mppi/lambda_2p5``, see ``variant_path``)::

    V/scene                                   origin of V's 2-D view (screen frame, y down)
    V/scene/world                             static Transform3D(scale=[1, -1, 1]): world, y up, m
    V/scene/world/goals                       static: candidate goals, the true goal highlighted
    V/scene/world/executed                    executed path so far             steps 0..T
    V/scene/world/position                    current position                 steps 0..T
    V/scene/world/heading                     current heading (arrow)          steps 0..T
    V/scene/world/plan                        the plan made at this step       steps 0..T-1
    V/scene/world/rollouts                    best rollouts, colour by weight  steps 0..T-1
    V/scene/world/prediction/<goal>/mean      the observer's mode means        steps 0..T-1
    V/scene/world/prediction/<goal>/ellipses  2-sigma covariance ellipses      steps 0..T-1
    V/belief/<goal>                           observer belief per goal         steps 0..T
    V/metrics/speed_mps                       executed v                       steps 0..T-1
    V/metrics/abs_omega_radps                 executed |omega|                 steps 0..T-1
    V/metrics/distance_to_true_goal_m         ||position - true goal||         steps 0..T
    V/metrics/plan_cost                       total planned cost               steps 0..T-1
    V/metrics/plan_change_m2                  time-aligned plan change         steps 1..T-1
    V/summary                                 static markdown table of the final metrics
    V/planner_status                          text log, only for steps whose status is not "ok"

Step ``t`` is the planning step at simulation time ``t * dt_s``: the agent is at ``states[t]`` and
plans, and the observer's belief is ``beliefs[t]``. State-based entities also have step ``T``
(the final state), mirroring ``EpisodeLog``'s ``(T + 1)``-long ``states`` and ``beliefs``.
Every entity is on two timelines: ``step`` (sequence) and ``sim_time`` (duration).

The 2-D view's origin is ``V/scene`` rather than the flipped ``V/scene/world`` itself because a view
ignores the transform logged on its own origin entity (rerun-io/rerun#8440): the flip must sit on a
child of the origin.

Naming, timelines and determinism: ``pa_compare.recording.stream``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pa_compare.core.types import EpisodeLog
from pa_compare.families.shared_metrics import plan_changes_aligned
from pa_compare.recording.drawing import (
    AGENT_COLOUR,
    GOAL_COLOURS,
    PLAN_COLOUR,
    TRUE_GOAL_COLOUR,
    VARIANT_COLOURS,
    best_rollouts,
    covariance_ellipse_points,
    weight_colours,
)
from pa_compare.recording.stream import (
    RecordingConfig,
    duration_ns,
    send_columns,
    set_step,
    ui_points,
    with_alpha,
    world_entity,
)
from pa_compare.recording.variants import LoggedVariant, VariantRecorder, check_names, log_series_style, log_summary

#: Series under ``V/metrics`` and what each shows, in blueprint order.
STEP_METRICS: dict[str, str] = {
    "speed_mps": "speed v (m/s)",
    "abs_omega_radps": "|omega| (rad/s)",
    "distance_to_true_goal_m": "distance to true goal (m)",
    "plan_cost": "planned cost",
    "plan_change_m2": "plan change (m^2)",
    "predictability_lambda": "predictability weight lambda_t",
}


@dataclass(frozen=True)
class _RecordedVariant(LoggedVariant):
    """What the blueprint needs to know about one logged variant."""

    true_goal_name: str


class EpisodeRecorder(VariantRecorder):
    """One ``.rrd`` recording holding any number of episode variants side by side.

    Data is buffered in memory by the stream until ``save`` writes it, because the default
    blueprint names every variant's views and is only known once all variants are logged.

    Example::

        recorder = EpisodeRecorder("single-agent")
        recorder.log_single_agent_episode(variant_path("mppi", 10.0), log, metrics)
        recorder.save("recordings/single_agent.rrd")
    """

    def __init__(self, recording_id: str, config: RecordingConfig | None = None) -> None:
        """Create the stream; nothing is spawned, served or written until ``save``.

        Args:
            recording_id: the recording's id; a fixed string (e.g. ``"single-agent"``) so the
                same inputs give the same recording.
            config: what to draw; defaults to ``RecordingConfig()``.
        """
        super().__init__(recording_id, config if config is not None else RecordingConfig())
        self._variants: list[_RecordedVariant] = []

    def log_single_agent_episode(self, variant: str, log: EpisodeLog, metrics: dict[str, float]) -> None:
        """Log one single-agent episode under the entity prefix ``variant``.

        Args:
            variant: entity prefix, e.g. ``variant_path("mppi", 10.0)``; unique in this recording.
            log: the episode.
            metrics: final scalar metrics of the episode (e.g. ``pa_compare.families.single_agent.metrics``), shown once
                as a static table in dict order.
        """
        self._start_variant(variant)
        check_names("goal_names", log.goal_names)
        colour = VARIANT_COLOURS[len(self._variants) % len(VARIANT_COLOURS)]
        stream = self._stream
        _log_static_scene(stream, variant, log)
        _log_series_styles(stream, variant, log, colour)
        _log_steps(stream, variant, log, self.config)
        _send_series(stream, variant, log)
        _log_summary(stream, variant, log, metrics)
        # Cut this variant's chunks here, at a point fixed by the data rather than by a timer.
        stream.flush()
        self._variants.append(_RecordedVariant(variant, log.goal_names[log.true_goal_index]))

    def blueprint(self) -> rrb.Blueprint:
        """The default layout (``VariantRecorder._layout``): one 2-D view per variant in a row, time series below."""
        belief = rrb.TimeSeriesView(
            name="belief in the true goal",
            contents=[f"/{r.variant}/belief/{r.true_goal_name}" for r in self._variants],
        )
        metric_views = [
            rrb.TimeSeriesView(name=title, contents=[f"/{r.variant}/metrics/{metric}" for r in self._variants])
            for metric, title in STEP_METRICS.items()
        ]
        return self._layout(
            # The belief is the experiment's headline, so it gets its own pane; the per-step
            # metrics and the summaries share tabbed panes to stay legible next to it.
            [belief, rrb.Tabs(*metric_views, name="per-step metrics")],
            [2, 2],
            name="time series",
        )


def _log_static_scene(stream: rr.RecordingStream, variant: str, log: EpisodeLog) -> None:
    """The y-up flip and the goals: static, they hold at every time."""
    world = world_entity(variant)
    stream.log(world, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
    goal_count = len(log.goal_names)
    colours = GOAL_COLOURS[np.arange(goal_count) % len(GOAL_COLOURS)].copy()
    colours[log.true_goal_index] = TRUE_GOAL_COLOUR
    radii = np.full(goal_count, 0.35, dtype=np.float32)
    radii[log.true_goal_index] = 0.6
    labels = [
        f"{name} (true goal)" if index == log.true_goal_index else name for index, name in enumerate(log.goal_names)
    ]
    stream.log(
        f"{world}/goals",
        rr.Points2D(
            np.asarray(log.goals, dtype=np.float32),
            radii=radii,
            colors=colours,
            labels=labels,
            show_labels=True,
            draw_order=5.0,
        ),
        static=True,
    )


def _log_series_styles(stream: rr.RecordingStream, variant: str, log: EpisodeLog, colour: np.ndarray) -> None:
    """Static line styles and legend names: the variant's colour in every shared plot."""
    for index, name in enumerate(log.goal_names):
        # Within a variant the goals are told apart by the goal palette; the true goal's line
        # uses the variant colour because that is the one the shared belief view shows.
        goal_colour = colour if index == log.true_goal_index else GOAL_COLOURS[index % len(GOAL_COLOURS)]
        log_series_style(stream, f"{variant}/belief/{name}", goal_colour, f"{variant} P({name})")
    for metric in STEP_METRICS:
        log_series_style(stream, f"{variant}/metrics/{metric}", colour, variant)


def _log_steps(stream: rr.RecordingStream, variant: str, log: EpisodeLog, config: RecordingConfig) -> None:
    """Per step: where the agent is and has been, and what it planned and predicted."""
    world = world_entity(variant)
    times_ns = duration_ns(log.times_s)
    positions = np.asarray(log.states[:, :2], dtype=np.float32)  # (T + 1, 2)
    headings = np.asarray(log.states[:, 2], dtype=float)
    for step in range(log.num_steps + 1):
        set_step(stream, step, times_ns[step])
        stream.log(
            f"{world}/executed",
            rr.LineStrips2D([positions[: step + 1]], colors=AGENT_COLOUR, radii=ui_points(1.5), draw_order=4.0),
        )
        stream.log(
            f"{world}/position",
            rr.Points2D(positions[step : step + 1], colors=AGENT_COLOUR, radii=0.25, draw_order=6.0),
        )
        direction = config.heading_arrow_m * np.array([[np.cos(headings[step]), np.sin(headings[step])]])
        stream.log(
            f"{world}/heading",
            rr.Arrows2D(
                origins=positions[step : step + 1],
                vectors=direction.astype(np.float32),
                colors=AGENT_COLOUR,
                draw_order=6.0,
            ),
        )
        if step < log.num_steps:
            _log_plan(stream, world, log, step, config)
            _log_prediction(stream, world, log, step, config)
            if log.plan_statuses[step] != "ok":
                stream.log(
                    f"{variant}/planner_status",
                    rr.TextLog(f"step {step}: {log.plan_statuses[step]}", level=rr.TextLogLevel.WARN),
                )
    stream.reset_time()


def _log_plan(stream: rr.RecordingStream, world: str, log: EpisodeLog, step: int, config: RecordingConfig) -> None:
    """The plan of ``step`` and its best rollouts coloured by weight."""
    plan = np.asarray(log.plan_states[step, :, :2], dtype=np.float32)  # (H + 1, 2)
    stream.log(
        f"{world}/plan",
        rr.LineStrips2D([plan], colors=PLAN_COLOUR, radii=ui_points(2.0), draw_order=3.0),
    )
    if config.max_rollouts == 0 or log.rollouts.shape[1] == 0:
        return
    strips, weights = best_rollouts(log.rollouts[step], log.rollout_weights[step], config.max_rollouts)
    stream.log(
        f"{world}/rollouts",
        rr.LineStrips2D(strips, colors=weight_colours(weights), radii=ui_points(0.75), draw_order=1.0),
    )


def _log_prediction(
    stream: rr.RecordingStream, world: str, log: EpisodeLog, step: int, config: RecordingConfig
) -> None:
    """Mode means and covariance ellipses of the observer's prediction at ``step``.

    Line width and opacity grow with the mode's weight (the observer's belief), so the
    wrong-belief mode visibly fades as the observer learns.
    """
    weights = np.asarray(log.prediction_weights[step], dtype=float)  # (H, G)
    means = np.asarray(log.prediction_means[step], dtype=float)  # (H, G, 2)
    covariances = np.asarray(log.prediction_covariances[step], dtype=float)  # (H, G, 2, 2)
    horizon = means.shape[0]
    rows = np.arange(config.ellipse_every_steps - 1, horizon, config.ellipse_every_steps)
    for goal, name in enumerate(log.goal_names):
        base = GOAL_COLOURS[goal % len(GOAL_COLOURS)]
        weight = float(np.clip(weights[0, goal], 0.0, 1.0))
        stream.log(
            f"{world}/prediction/{name}/mean",
            rr.LineStrips2D(
                [means[:, goal].astype(np.float32)],
                colors=with_alpha(base, 0.2 + 0.8 * weight),
                radii=ui_points(0.5 + 3.5 * weight),
                draw_order=2.0,
            ),
        )
        outlines = covariance_ellipse_points(
            means[rows, goal], covariances[rows, goal], config.ellipse_sigma, config.ellipse_points
        )
        alphas = 0.15 + 0.6 * np.clip(weights[rows, goal], 0.0, 1.0)
        stream.log(
            f"{world}/prediction/{name}/ellipses",
            rr.LineStrips2D(
                outlines,
                colors=np.stack([with_alpha(base, alpha) for alpha in alphas]),
                radii=ui_points(1.0),
                draw_order=2.0,
            ),
        )


def _send_series(stream: rr.RecordingStream, variant: str, log: EpisodeLog) -> None:
    """The single-agent episode's time series: beliefs and per-step metrics."""
    steps = np.arange(log.num_steps + 1)
    times_ns = duration_ns(log.times_s)
    state_steps, plan_steps, change_steps = steps, steps[:-1], steps[1:-1]
    goal = np.asarray(log.goals[log.true_goal_index], dtype=float)
    beliefs = [(f"belief/{name}", state_steps, log.beliefs[:, i]) for i, name in enumerate(log.goal_names)]
    distances = np.linalg.norm(log.states[:, :2] - goal, axis=-1)
    series = [
        *beliefs,
        ("metrics/speed_mps", plan_steps, log.controls[:, 0]),
        ("metrics/abs_omega_radps", plan_steps, np.abs(log.controls[:, 1])),
        ("metrics/distance_to_true_goal_m", state_steps, distances),
        ("metrics/plan_cost", plan_steps, log.plan_costs),
        ("metrics/plan_change_m2", change_steps, plan_changes_aligned(log.plan_states[..., :2])),
        # Empty for logs made before it was logged (then not sent); nan for the lexicographic ess/spread rules.
        (
            "metrics/predictability_lambda",
            plan_steps[: log.predictability_lambdas.shape[0]],
            log.predictability_lambdas,
        ),
    ]
    send_columns(stream, variant, series, times_ns)


def _log_summary(stream: rr.RecordingStream, variant: str, log: EpisodeLog, metrics: dict[str, float]) -> None:
    """The episode's final metrics as one static markdown table, in the dict's order."""
    description = (
        f"{log.num_steps} steps of {log.dt_s:g} s, true goal {log.goal_names[log.true_goal_index]}, "
        f"reached: {'yes' if log.reached_goal else 'no'}"
    )
    log_summary(stream, variant, description, metrics)
