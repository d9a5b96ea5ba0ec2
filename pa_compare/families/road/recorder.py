"""Rerun recordings of road episodes: the road, every vehicle's footprint, plan, prediction and series.

Built on ``pa_compare.recording.stream`` (naming, timelines, determinism); the entity layout is in
``RoadRecorder``'s docstring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pa_compare.core.roads import Polyline
from pa_compare.core.types import RoadEpisodeLog
from pa_compare.families.road.metrics import accelerations, speeds, vehicle_corners, yaw_rates
from pa_compare.recording.drawing import (
    PLAN_COLOUR,
    best_rollouts,
    covariance_ellipse_points,
    footprint_fill_strips,
    footprint_outlines,
    vehicle_colours,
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

REPLAYED_COLOUR = np.array([120, 120, 120], dtype=np.uint8)
HUMAN_COLOUR = np.array([20, 20, 20], dtype=np.uint8)
#: Per-vehicle series under ``V/metrics/<series>/<vehicle>`` and their titles, in blueprint order.
ROAD_SERIES: dict[str, str] = {
    "speed_mps": "speed (m/s)",
    "go_weight": "predicted go weight",
    "acceleration_mps2": "acceleration (m/s^2)",
    "yaw_rate_radps": "yaw rate (rad/s)",
    "plan_cost": "planned cost",
    "predictability_lambda": "predictability weight lambda_t",
}


_ROAD_BOUNDARY_COLOUR = np.array([200, 200, 200], dtype=np.uint8)


_ROAD_CENTRE_COLOUR = np.array([110, 110, 110], dtype=np.uint8)


_CONFLICT_COLOUR = np.array([255, 60, 60], dtype=np.uint8)


ROAD_VIEW_MARGIN_M = 10.0  # room around the starts, goals and conflict points in the 2-D view


@dataclass(frozen=True)
class RoadRecordingConfig(RecordingConfig):
    """``RecordingConfig`` for road episodes.

    Attributes:
        prediction_modes: also draw the go and yield modes' means (faint), not only the merged Gaussian.
        max_rollouts, heading_arrow_m: as in ``RecordingConfig``, with road-sized defaults.
    """

    max_rollouts: int = 8
    heading_arrow_m: float = 3.5  # from the centre: 1.25 m past the front bumper of a 4.5 m car
    prediction_modes: bool = True


def road_view_bounds(log: RoadEpisodeLog) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(x_range, y_range)`` (m, world frame) framing where the vehicles interact.

    The starts, the goals and the conflict points, with ``ROAD_VIEW_MARGIN_M`` around them: the
    road (120 m of main road) and the extended paths vehicles keep driving after their goal are
    much larger, and framing all of it would shrink the cars to a few pixels.
    """
    paths = [Polyline(path) for path in log.reference_paths]
    goals = [path.pose_at(np.array(s))[0] for path, s in zip(paths, log.goal_progress_m)]
    conflicts = [paths[first].pose_at(np.array(first_s))[0] for first, _, first_s, _ in log.conflicts]
    points = np.concatenate([log.states[0, :, :2], np.reshape(goals, (-1, 2)), np.reshape(conflicts, (-1, 2))])
    low, high = points.min(axis=0) - ROAD_VIEW_MARGIN_M, points.max(axis=0) + ROAD_VIEW_MARGIN_M
    return (float(low[0]), float(high[0])), (float(low[1]), float(high[1]))


@dataclass(frozen=True)
class _RoadVariant(LoggedVariant):
    """What the road blueprint needs to know about one logged variant: its name, scenario and frame (m)."""

    scenario: str
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]


class RoadRecorder(VariantRecorder):
    """One ``.rrd`` holding road episodes (``RoadEpisodeLog``), one entity prefix per variant.

    Example::

        recorder = RoadRecorder("t-junction")
        recorder.log_road_episode("t-junction/mppi/lambda_0", log_0, metrics_0)
        recorder.log_road_episode("t-junction/mppi/lambda_2p5", log_2p5, metrics_2p5)
        recorder.save("recordings/t-junction/t-junction.rrd")
    """

    def __init__(self, recording_id: str, config: RoadRecordingConfig | None = None) -> None:
        """Create the stream; nothing is written until ``save``.

        Args:
            recording_id: a fixed string, so the same inputs give the same recording.
            config: what to draw; defaults to ``RoadRecordingConfig()``.
        """
        super().__init__(recording_id, config if config is not None else RoadRecordingConfig())
        self._variants: list[_RoadVariant] = []

    def log_road_episode(self, variant: str, log: RoadEpisodeLog, metrics: dict[str, float]) -> None:
        """Log one ``RoadEpisodeLog`` under ``variant`` (unique in this recording).

        Args:
            variant: entity prefix, e.g. ``"t-junction/mppi/lambda_2p5"``.
            log: the episode.
            metrics: final scalar metrics shown once as a static table (leave wall-clock ones out:
                they would make two recordings of the same episode differ).
        """
        self._start_variant(variant)
        check_names("vehicle_names", log.vehicle_names)
        stream = self._stream
        # Each scene shows one variant: base colours there; shades tell variants apart in the shared plots.
        colours = vehicle_colours(log.num_vehicles)
        series_colours = vehicle_colours(log.num_vehicles, len(self._variants))
        _log_road_static(stream, variant, log, colours)
        for metric in ROAD_SERIES:
            for vehicle, name in enumerate(log.vehicle_names):
                log_series_style(
                    stream, f"{variant}/metrics/{metric}/{name}", series_colours[vehicle], f"{variant} {name}"
                )
        _log_road_steps(stream, variant, log, colours, self.config)
        _send_road_series(stream, variant, log)
        _log_road_summary(stream, variant, log, metrics)
        # Cut this variant's chunks here, at a point fixed by the data rather than by a timer.
        stream.flush()
        self._variants.append(_RoadVariant(variant, log.scenario, *road_view_bounds(log)))

    def log_replayed_vehicles(self, variant: str, log: RoadEpisodeLog) -> None:
        """The replayed (recorded, non-reactive) vehicles of ``variant``'s episode: grey footprints at every
        step they are present (none while absent), under ``world/replayed/<name>``."""
        self._check_open()
        if not log.replayed_names:
            return
        from pa_compare.costs.road import Footprint

        world = world_entity(variant)
        times_ns = duration_ns(log.times_s)
        steps = np.arange(log.num_steps + 1)
        for j, name in enumerate(log.replayed_names):
            present = log.replayed_present[: len(steps), j]
            length, width = log.replayed_sizes_m[j]
            states = np.nan_to_num(log.replayed_states[: len(steps), j])
            outlines = footprint_outlines(Footprint(float(length), float(width)).corners(states[:, :2], states[:, 2]))
            entity = f"{world}/replayed/{name}"
            self._stream.log(
                entity,
                rr.LineStrips2D.from_fields(colors=REPLAYED_COLOUR, radii=ui_points(1.0), draw_order=5.0),
                static=True,
            )
            self._stream.send_columns(
                entity,
                indexes=[rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=times_ns[steps])],
                columns=rr.LineStrips2D.columns(strips=[o for o, keep in zip(outlines, present) if keep]).partition(
                    present.astype(int)
                ),
            )

    def log_human_reference(self, variant: str, log: RoadEpisodeLog, positions: np.ndarray) -> None:
        """The ego's human reference ``(T + 1, 2)`` (NaN: not recorded): its whole track, static, dashed
        black, and the human's position at each step (``world/human``)."""
        self._check_open()
        world = world_entity(variant)
        track = np.asarray(positions, dtype=float)
        finite = np.all(np.isfinite(track), axis=1)
        self._stream.log(
            f"{world}/human/track",
            rr.LineStrips2D(
                [track[finite].astype(np.float32)],
                colors=HUMAN_COLOUR,
                radii=ui_points(1.5),
                labels=["human"],
                draw_order=3.5,
            ),
            static=True,
        )
        steps = np.arange(min(len(track), log.num_steps + 1))
        keep = steps[finite[steps]]
        if keep.size:
            times_ns = duration_ns(log.times_s)
            self._stream.log(
                f"{world}/human/position",
                rr.Points2D.from_fields(colors=HUMAN_COLOUR, radii=ui_points(5.0)),
                static=True,
            )
            self._stream.send_columns(
                f"{world}/human/position",
                indexes=[rr.TimeColumn("step", sequence=keep), rr.TimeColumn("sim_time", duration=times_ns[keep])],
                columns=rr.Points2D.columns(positions=track[keep].astype(np.float32)),
            )

    def log_prediction_modes(
        self, variant: str, log: RoadEpisodeLog, vehicle: int, means: np.ndarray, weights: np.ndarray
    ) -> None:
        """A multi-modal model's modes of planned vehicle ``vehicle``: ``(T, M, H, 2)`` means, ``(T, M)``
        weights, one strip per mode (opacity following its weight) under ``world/prediction/<name>/modes/m``."""
        self._check_open()
        world = world_entity(variant)
        name = log.vehicle_names[vehicle]
        times_ns = duration_ns(log.times_s)
        steps = np.arange(len(means))
        palette = np.array([[230, 180, 30], [40, 170, 80], [50, 110, 220], [200, 60, 160]], dtype=np.uint8)
        for mode in range(means.shape[1]):
            entity = f"{world}/prediction/{name}/modes/{mode}"
            colour = palette[mode % len(palette)]
            self._stream.log(entity, rr.LineStrips2D.from_fields(radii=ui_points(1.2), draw_order=1.9), static=True)
            self._stream.send_columns(
                entity,
                indexes=[rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=times_ns[steps])],
                columns=rr.LineStrips2D.columns(
                    strips=list(means[:, mode].astype(np.float32)),
                    colors=np.stack([with_alpha(colour, 0.2 + 0.8 * float(w)) for w in weights[:, mode]]),
                ),
            )

    def blueprint(self) -> rrb.Blueprint:
        """One 2-D view per variant side by side (framed on its vehicles), time series and summaries below."""
        # Variants of one scenario share one frame, so the views compare at the same scale.
        frames: dict[str, tuple[float, float, float, float]] = {}
        for r in self._variants:
            x0, x1, y0, y1 = frames.get(r.scenario, (*r.x_range_m, *r.y_range_m))
            frames[r.scenario] = (
                min(x0, r.x_range_m[0]),
                max(x1, r.x_range_m[1]),
                min(y0, r.y_range_m[0]),
                max(y1, r.y_range_m[1]),
            )
        bounds = []
        for r in self._variants:
            x0, x1, y0, y1 = frames[r.scenario]
            # The view's frame is the flipped one (y down): world y in [a, b] is view y in [-b, -a].
            bounds.append(rrb.VisualBounds2D(x_range=(x0, x1), y_range=(-y1, -y0)))
        series = [
            rrb.TimeSeriesView(name=title, contents=[f"/{r.variant}/metrics/{metric}/**" for r in self._variants])
            for metric, title in ROAD_SERIES.items()
        ]
        return self._layout(
            # Speed shows a deadlock at a glance, so it gets its own pane.
            [series[0], rrb.Tabs(*series[1:], name="per-step series")],
            [2, 2],
            bounds=bounds,
            name="time series",
            # Collapsed: the slider and play controls stay, the per-entity rows (many here) do not.
            time_panel="collapsed",
        )


def _log_road_static(stream: rr.RecordingStream, variant: str, log: RoadEpisodeLog, colours: np.ndarray) -> None:
    """The flip, the lanes, the conflict points and each vehicle's reference path and goal: once, static."""
    world = world_entity(variant)
    stream.log(world, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
    lanes = log.network.lanes
    boundaries = [np.asarray(side, dtype=np.float32) for lane in lanes for side in (lane.left, lane.right)]
    stream.log(
        f"{world}/road/boundaries",
        rr.LineStrips2D(boundaries, colors=_ROAD_BOUNDARY_COLOUR, radii=ui_points(1.5), draw_order=0.0),
        static=True,
    )
    stream.log(
        f"{world}/road/centre_lines",
        rr.LineStrips2D(
            [np.asarray(lane.centre.vertices, dtype=np.float32) for lane in lanes],
            colors=_ROAD_CENTRE_COLOUR,
            radii=ui_points(0.5),
            labels=[f"lane {lane.lane_id}" for lane in lanes],
            show_labels=False,
            draw_order=0.5,
        ),
        static=True,
    )
    if log.conflicts:
        points = [
            Polyline(log.reference_paths[first]).pose_at(np.array(first_s))[0] for first, _, first_s, _ in log.conflicts
        ]
        labels = [
            f"conflict {log.vehicle_names[first]}-{log.vehicle_names[second]}" for first, second, _, _ in log.conflicts
        ]
        stream.log(
            f"{world}/road/conflicts",
            rr.Points2D(
                np.asarray(points, dtype=np.float32),
                radii=0.6,
                colors=_CONFLICT_COLOUR,
                labels=labels,
                show_labels=False,
                draw_order=5.0,
            ),
            static=True,
        )
    for vehicle, name in enumerate(log.vehicle_names):
        path = Polyline(log.reference_paths[vehicle])
        base = f"{world}/vehicles/{name}"
        stream.log(
            f"{base}/reference",
            rr.LineStrips2D(
                [path.vertices.astype(np.float32)],
                colors=with_alpha(colours[vehicle], 0.35),
                radii=ui_points(1.0),
                draw_order=1.0,
            ),
            static=True,
        )
        goal, _ = path.pose_at(np.array(log.goal_progress_m[vehicle]))
        stream.log(
            f"{base}/goal",
            rr.Points2D(
                np.asarray(goal, np.float32)[None],
                radii=0.8,
                colors=colours[vehicle],
                labels=[f"goal {name}"],
                show_labels=True,
                draw_order=5.0,
            ),
            static=True,
        )


def _log_road_steps(
    stream: rr.RecordingStream, variant: str, log: RoadEpisodeLog, colours: np.ndarray, config: RoadRecordingConfig
) -> None:
    """Per vehicle: footprints, headings and paths (steps 0..T), plans, rollouts and predictions (0..T-1).

    Sent column-wise, one ``send_columns`` per entity (a log call per step and entity costs ~0.5 ms,
    which made recording a 15 s episode as slow as simulating it); what does not change over time
    (colours, radii, labels) is logged once as static data of the same entity.
    """
    world = world_entity(variant)
    times_ns = duration_ns(log.times_s)
    state_steps, plan_steps = np.arange(log.num_steps + 1), np.arange(log.num_steps)
    positions = np.asarray(log.states[..., :2], dtype=np.float32)  # (T + 1, N, 2)
    outlines = footprint_outlines(vehicle_corners(log))  # (T + 1, N, 5, 2)
    bodies, body_radius_m = footprint_fill_strips(log.states, log.vehicle_length_m, log.vehicle_width_m)
    yaw = log.states[..., 2]
    arrows = (config.heading_arrow_m * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)).astype(np.float32)
    horizon = log.prediction_means.shape[2]
    rows = np.arange(config.ellipse_every_steps - 1, horizon, config.ellipse_every_steps)

    def send(entity: str, archetype, steps: np.ndarray, style, lengths=None, **columns) -> None:
        stream.log(entity, style, static=True)
        if steps.size == 0:
            return
        batch = archetype.columns(**columns)
        stream.send_columns(
            entity,
            indexes=[rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=times_ns[steps])],
            columns=batch if lengths is None else batch.partition(lengths),
        )

    strips = rr.LineStrips2D
    for vehicle, name in enumerate(log.vehicle_names):
        base, colour = f"{world}/vehicles/{name}", colours[vehicle]
        send(
            f"{base}/footprint",
            strips,
            state_steps,
            strips.from_fields(colors=colour, radii=ui_points(1.25), labels=[name], show_labels=True, draw_order=6.0),
            strips=list(outlines[:, vehicle]),
        )
        # 2-D views have no filled polygons: a strip as wide as the car fills the box (round ends inside it).
        send(
            f"{base}/body",
            strips,
            state_steps,
            strips.from_fields(colors=with_alpha(colour, 0.45), radii=body_radius_m, draw_order=5.5),
            strips=list(bodies[:, vehicle]),
        )
        send(
            f"{base}/heading",
            rr.Arrows2D,
            state_steps,
            rr.Arrows2D.from_fields(colors=colour, radii=ui_points(1.0), draw_order=6.0),
            origins=positions[:, vehicle],
            vectors=arrows[:, vehicle],
        )
        send(
            f"{base}/executed",
            strips,
            state_steps,
            strips.from_fields(colors=colour, radii=ui_points(1.5), draw_order=4.0),
            strips=[positions[: step + 1, vehicle] for step in state_steps],
        )
        send(
            f"{base}/plan",
            strips,
            plan_steps,
            strips.from_fields(colors=PLAN_COLOUR, radii=ui_points(2.0), draw_order=3.0),
            strips=list(log.plan_states[:, vehicle, :, :2].astype(np.float32)),
        )
        if config.max_rollouts and log.rollouts.shape[2]:
            best = [
                best_rollouts(log.rollouts[step, vehicle], log.rollout_weights[step, vehicle], config.max_rollouts)[0]
                for step in plan_steps
            ]
            send(
                f"{base}/rollouts",
                strips,
                plan_steps,
                strips.from_fields(colors=with_alpha(colour, 0.25), radii=ui_points(0.5), draw_order=1.5),
                lengths=[len(b) for b in best],
                strips=[strip for b in best for strip in b],
            )
        prediction = f"{world}/prediction/{name}"
        send(
            f"{prediction}/mean",
            strips,
            plan_steps,
            strips.from_fields(colors=with_alpha(colour, 0.9), radii=ui_points(3.0), draw_order=2.0),
            strips=list(log.prediction_means[:, vehicle].astype(np.float32)),
        )
        ellipses = covariance_ellipse_points(
            log.prediction_means[:, vehicle, rows],
            log.prediction_covariances[:, vehicle, rows],
            config.ellipse_sigma,
            config.ellipse_points,
        )  # (T, E, P + 1, 2)
        send(
            f"{prediction}/ellipses",
            strips,
            plan_steps,
            strips.from_fields(colors=with_alpha(colour, 0.6), radii=ui_points(1.0), draw_order=2.0),
            lengths=[rows.size] * log.num_steps,
            strips=list(ellipses.reshape(-1, *ellipses.shape[-2:])),
        )
        if config.prediction_modes:
            go_weight = np.clip(log.go_weights[:, vehicle], 0.0, 1.0)
            for mode, (label, weight) in enumerate((("go", go_weight), ("yield", 1.0 - go_weight))):
                # Opacity follows the mode's weight, so the mode the model believes in stands out.
                send(
                    f"{prediction}/{label}",
                    strips,
                    plan_steps,
                    strips.from_fields(radii=ui_points(1.0), labels=[label], show_labels=False, draw_order=1.8),
                    strips=list(log.mode_means[:, vehicle, mode].astype(np.float32)),
                    colors=np.stack([with_alpha(colour, 0.15 + 0.5 * w) for w in weight]),
                )
    for step in plan_steps:
        if any(status != "ok" for status in log.plan_statuses[step]):
            set_step(stream, int(step), times_ns[step])
            text = ", ".join(
                f"{name}: {status}"
                for name, status in zip(log.vehicle_names, log.plan_statuses[step])
                if status != "ok"
            )
            stream.log(f"{variant}/planner_status", rr.TextLog(f"step {step}: {text}", level=rr.TextLogLevel.WARN))
    stream.reset_time()


def _send_road_series(stream: rr.RecordingStream, variant: str, log: RoadEpisodeLog) -> None:
    """Per vehicle: speed (states, steps 0..T); go weight, executed acceleration and yaw rate, plan cost (0..T-1)."""
    steps = np.arange(log.num_steps + 1)
    values = {
        "speed_mps": (steps, speeds(log)),
        "go_weight": (steps[:-1], log.go_weights),
        "acceleration_mps2": (steps[:-1], accelerations(log)),
        "yaw_rate_radps": (steps[:-1], yaw_rates(log)),
        "plan_cost": (steps[:-1], log.plan_costs),
        # (T, N); empty (not sent) for logs made before it was logged; nan for the lexicographic ess/spread rules.
        "predictability_lambda": (steps[: log.predictability_lambdas.shape[0]], log.predictability_lambdas),
    }
    series = [
        (f"metrics/{metric}/{name}", values[metric][0], values[metric][1][:, vehicle])
        for metric in ROAD_SERIES
        for vehicle, name in enumerate(log.vehicle_names)
        if values[metric][0].size
    ]
    send_columns(stream, variant, series, duration_ns(log.times_s))


def _log_road_summary(stream: rr.RecordingStream, variant: str, log: RoadEpisodeLog, metrics: dict[str, float]) -> None:
    """The final metrics, each vehicle's arrival and the conflict points, as one static markdown document."""
    arrivals = ", ".join(
        f"{name}: {log.dt_s * step:.1f} s" if step >= 0 else f"{name}: not arrived"
        for name, step in zip(log.vehicle_names, log.arrival_steps)
    )
    priority = ", ".join(name for name, flag in zip(log.vehicle_names, log.has_priority) if flag) or "none"
    conflicts = [
        f"| {log.vehicle_names[a]} at {sa:.1f} m | {log.vehicle_names[b]} at {sb:.1f} m |"
        for a, b, sa, sb in log.conflicts
    ]
    description = (
        f"{log.scenario}: {log.num_steps} steps of {log.dt_s:g} s; right of way: {priority}; arrivals: {arrivals}"
    )
    heading = "Conflict points (arc length on each reference path):"
    more = ["", heading, "", "| vehicle | vehicle |", "|---|---|", *conflicts] if conflicts else []
    log_summary(stream, variant, description, metrics, more)
