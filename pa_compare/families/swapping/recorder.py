"""Rerun recordings of swapping-task episodes: every agent, its plan, the game's predictions, pair links.

Built on ``pa_compare.recording.stream`` (naming, timelines, determinism); the entity layout is in
``MultiAgentRecorder``'s docstring.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pa_compare.families.swapping.metrics import PASSING_WINDING_RAD, pair_distances, pair_windings, total_turn
from pa_compare.recording.drawing import (
    PLAN_COLOUR,
    VARIANT_COLOURS,
    best_rollouts,
    covariance_ellipse_points,
    vehicle_colours,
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
from pa_compare.recording.variants import LoggedVariant, VariantRecorder, log_series_style, log_summary

_CCW_COLOUR = np.array([46, 160, 67], dtype=np.uint8)


_CW_COLOUR = np.array([255, 127, 14], dtype=np.uint8)


PASSING_LINK_RANGE_M = 5.0  # pairs closer than this are linked in the passing view


#: The series logged per agent (``V/metrics/<series>/<agent>``); the others are one line per variant.
PER_AGENT_SERIES: tuple[str, ...] = ("speed", "predictability_lambda")

MULTI_AGENT_SERIES: dict[str, str] = {
    "min_separation_m": "minimum pair distance (m)",
    "speed": "speed v (m/s)",
    "game_iterations": "game solver iterations",
    "predictability_lambda": "predictability weight lambda_t",
}


def predicted_pair_turns(game_states: np.ndarray) -> np.ndarray:
    """``(P,)`` signed rotation (rad) of each pair's predicted relative vector over the game horizon.

    Args:
        game_states: ``(N, H + 1, 3)`` one step's equilibrium. Pairs ``i < j`` in lexicographic order.
    """
    first, second = np.triu_indices(game_states.shape[0], k=1)
    return total_turn(game_states[second, :, :2] - game_states[first, :, :2])  # (P, H + 1, 2) -> (P,)


class MultiAgentRecorder(VariantRecorder):
    """One ``.rrd`` holding multi-agent episodes, one entity prefix per variant: one 2-D view per
    variant side by side, and time-series views shared by every variant.

    Entity layout of one variant ``V`` (e.g. ``swap-sym/mppi/lambda_2p5``, see ``variant_entity``)::

        V/scene                                   origin of V's 2-D view (screen frame, y down)
        V/scene/world                             static Transform3D(scale=[1, -1, 1]): world, y up, m
        V/scene/world/goals                       static: every agent's goal
        V/scene/world/agents/<i>/{executed,body,heading}     steps 0..T
        V/scene/world/agents/<i>/{plan,rollouts}             steps 0..T-1
        V/scene/world/game/<i>/{mean,ellipses}    the game's prediction of agent i   steps 0..T-1
        V/scene/world/passing                     links between close pairs, CCW/CW  steps 0..T-1
        V/metrics/min_separation_m                minimum pair distance              steps 0..T
        V/metrics/game_iterations                 game solver iterations             steps 0..T-1
        V/metrics/speed/<i>                       agent i's executed v               steps 0..T-1
        V/summary                                 static markdown: final metrics, passing sides

    In the scenes every agent keeps its colour; in the shared plots each variant has its own colour
    (one-line series) or its own shade of the agent colours (speeds), and its name in the legend.

    Example::

        recorder = MultiAgentRecorder("swap-sym")
        recorder.log_multi_agent_episode("swap-sym/mppi/lambda_0", log_0, metrics_0)
        recorder.log_multi_agent_episode("swap-sym/mppi/lambda_2p5", log_2p5, metrics_2p5)
        recorder.save("recordings/swap-sym/swap-sym.rrd")
    """

    def __init__(self, recording_id: str, config: RecordingConfig | None = None) -> None:
        super().__init__(recording_id, config if config is not None else RecordingConfig(max_rollouts=8))

    def log_multi_agent_episode(self, variant: str, log, metrics: dict[str, float]) -> None:
        """Log one ``MultiAgentEpisodeLog`` under ``variant`` (unique in this recording)."""
        self._start_variant(variant)
        stream = self._stream
        world = world_entity(variant)
        colours = VARIANT_COLOURS[np.arange(log.num_agents) % len(VARIANT_COLOURS)]
        stream.log(world, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        stream.log(
            f"{world}/goals",
            rr.Points2D(
                np.asarray(log.goals, np.float32),
                radii=0.3,
                colors=colours,
                labels=[f"goal {i}" for i in range(log.num_agents)],
                show_labels=True,
                draw_order=5.0,
            ),
            static=True,
        )
        # Shared plots: the variant's own shade of the agent colours, and its name in the legend.
        series_colours = vehicle_colours(log.num_agents, len(self._variants))
        for agent in range(log.num_agents):
            for name in PER_AGENT_SERIES:
                log_series_style(
                    stream, f"{variant}/metrics/{name}/{agent}", series_colours[agent], f"{variant} agent {agent}"
                )
        variant_colour = VARIANT_COLOURS[len(self._variants) % len(VARIANT_COLOURS)]
        for name in ("min_separation_m", "game_iterations"):
            log_series_style(stream, f"{variant}/metrics/{name}", variant_colour, variant)
        _log_multi_steps(stream, world, log, colours, self.config)
        _send_multi_series(stream, variant, log)
        _log_multi_summary(stream, variant, log, metrics)
        stream.flush()
        self._variants.append(LoggedVariant(variant))

    def blueprint(self) -> rrb.Blueprint:
        """The default layout (``VariantRecorder._layout``): a 2-D view per variant in a row, the series in tabs below."""
        series = [
            rrb.TimeSeriesView(
                name=title,
                contents=[
                    f"/{variant}/metrics/{name}/**" if name in PER_AGENT_SERIES else f"/{variant}/metrics/{name}"
                    for variant in self.variants
                ],
            )
            for name, title in MULTI_AGENT_SERIES.items()
        ]
        return self._layout([rrb.Tabs(*series, name="per-step metrics")], [2])


def _log_multi_steps(stream, world: str, log, colours: np.ndarray, config: RecordingConfig) -> None:
    """Per step: bodies, paths, plans, rollouts, the shared game prediction and the passing links."""
    times_ns = duration_ns(log.times_s)
    positions = np.asarray(log.states[..., :2], dtype=np.float32)  # (T + 1, N, 2)
    first, second = np.triu_indices(log.num_agents, k=1)
    horizon = log.game_states.shape[2] - 1
    rows = np.arange(config.ellipse_every_steps - 1, horizon, config.ellipse_every_steps)
    covariance = log.game_prediction_std_m**2 * np.eye(2)
    for step in range(log.num_steps + 1):
        set_step(stream, step, times_ns[step])
        for agent in range(log.num_agents):
            base = f"{world}/agents/{agent}"
            colour = colours[agent]
            stream.log(
                f"{base}/executed",
                rr.LineStrips2D([positions[: step + 1, agent]], colors=colour, radii=ui_points(1.5), draw_order=4.0),
            )
            stream.log(
                f"{base}/body",
                rr.Points2D(
                    positions[step, agent][None],
                    radii=log.agent_radius_m,
                    colors=with_alpha(colour, 0.6),
                    labels=[str(agent)],
                    draw_order=6.0,
                ),
            )
            heading = log.states[step, agent, 2]
            stream.log(
                f"{base}/heading",
                rr.Arrows2D(
                    origins=positions[step, agent][None],
                    vectors=(config.heading_arrow_m * np.array([[np.cos(heading), np.sin(heading)]])).astype(
                        np.float32
                    ),
                    colors=colour,
                    draw_order=6.0,
                ),
            )
            if step == log.num_steps:
                continue
            stream.log(
                f"{base}/plan",
                rr.LineStrips2D(
                    [log.plan_states[step, agent, :, :2].astype(np.float32)],
                    colors=PLAN_COLOUR,
                    radii=ui_points(1.5),
                    draw_order=3.0,
                ),
            )
            if config.max_rollouts and log.rollouts.shape[2]:
                strips, weights = best_rollouts(
                    log.rollouts[step, agent], log.rollout_weights[step, agent], config.max_rollouts
                )
                stream.log(
                    f"{base}/rollouts",
                    rr.LineStrips2D(strips, colors=weight_colours(weights), radii=ui_points(0.5), draw_order=1.0),
                )
            means = log.game_states[step, agent, 1:, :2]
            stream.log(
                f"{world}/game/{agent}/mean",
                rr.LineStrips2D(
                    [means.astype(np.float32)], colors=with_alpha(colour, 0.9), radii=ui_points(3.0), draw_order=2.0
                ),
            )
            outlines = covariance_ellipse_points(
                means[rows], np.broadcast_to(covariance, (rows.size, 2, 2)), config.ellipse_sigma, config.ellipse_points
            )
            stream.log(
                f"{world}/game/{agent}/ellipses",
                rr.LineStrips2D(outlines, colors=with_alpha(colour, 0.5), radii=ui_points(1.0), draw_order=2.0),
            )
        if step == log.num_steps:
            continue
        gaps = np.linalg.norm(positions[step, first] - positions[step, second], axis=-1)
        close = np.flatnonzero(gaps < PASSING_LINK_RANGE_M)
        turns = predicted_pair_turns(log.game_states[step])
        links = np.stack([positions[step, first[close]], positions[step, second[close]]], axis=1)
        link_colours = np.where((turns[close] >= 0)[:, None], _CCW_COLOUR, _CW_COLOUR)
        labels = ["CCW" if turns[p] >= 0 else "CW" for p in close]
        stream.log(
            f"{world}/passing",
            rr.LineStrips2D(links, colors=link_colours, radii=ui_points(2.5), labels=labels, draw_order=5.0),
        )
    stream.reset_time()


def _send_multi_series(stream, variant: str, log) -> None:
    steps = np.arange(log.num_steps + 1)
    times_ns = duration_ns(log.times_s)
    series = [
        ("metrics/min_separation_m", steps, np.min(pair_distances(log), axis=1)),
        ("metrics/game_iterations", steps[:-1], log.game_iterations.astype(np.float64)),
    ]
    series += [(f"metrics/speed/{agent}", steps[:-1], log.controls[:, agent, 0]) for agent in range(log.num_agents)]
    lambdas = log.predictability_lambdas  # (T, N), nan while parked; empty for logs made before it was logged
    series += [
        (f"metrics/predictability_lambda/{agent}", steps[: lambdas.shape[0]], lambdas[:, agent])
        for agent in range(lambdas.shape[1])
    ]
    send_columns(stream, variant, series, times_ns)


def _log_multi_summary(stream, variant: str, log, metrics: dict[str, float]) -> None:
    first, second = np.triu_indices(log.num_agents, k=1)
    sides = []
    for pair, winding in enumerate(pair_windings(log)):
        side = (
            ("counter-clockwise" if winding > 0 else "clockwise")
            if abs(winding) > PASSING_WINDING_RAD
            else "did not pass"
        )
        sides.append(f"| {first[pair]}-{second[pair]} | {winding:+.2f} | {side} |")
    arrived = ", ".join(
        f"{agent}: {log.dt_s * step:.1f} s" if step >= 0 else f"{agent}: never"
        for agent, step in enumerate(log.arrival_steps)
    )
    description = f"{log.num_steps} steps of {log.dt_s:g} s; arrivals {arrived}"
    heading = "Passing side per pair (total rotation of the relative vector, rad):"
    log_summary(
        stream, variant, description, metrics, ["", heading, "", "| pair | rotation | side |", "|---|---|---|", *sides]
    )
