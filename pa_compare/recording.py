"""Rerun recordings of closed-loop episodes: the only module in ``pa_compare`` that imports rerun.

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

``MultiAgentRecorder`` (swapping tasks) and ``RoadRecorder`` (road episodes) follow the same
conventions; their entity layouts are given where they are defined below.

Determinism: the same inputs give recordings that ``rerun rrd compare`` reports equal. Wall-clock
``log_time`` stamping is disabled; the automatic recording properties (their start time is the
wall clock) are not sent; the chunk batcher cuts chunks by size and at an explicit flush after
each variant, never on its wall-clock tick; times are whole nanoseconds computed here. The bytes
still differ between runs: every row and chunk id is a time-based TUID, and the blueprint gets a
random store id and random view ids; ``rerun rrd compare`` ignores those (and blueprints).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pa_compare.metrics import (
    PASSING_WINDING_RAD,
    pair_distances,
    pair_windings,
    plan_changes_aligned,
    total_turn,
)
from pa_compare.metrics_road import accelerations, speeds, vehicle_corners, yaw_rates
from pa_compare.roads import Polyline
from pa_compare.types import EpisodeLog, RoadEpisodeLog
from pa_compare.validation import check_positive, check_positive_int

APPLICATION_ID = "pa-compare"

#: Series under ``V/metrics`` and what each shows, in blueprint order.
STEP_METRICS: dict[str, str] = {
    "speed_mps": "speed v (m/s)",
    "abs_omega_radps": "|omega| (rad/s)",
    "distance_to_true_goal_m": "distance to true goal (m)",
    "plan_cost": "planned cost",
    "plan_change_m2": "plan change (m^2)",
}

# One colour per variant (Tableau 10), reused in every view so a variant is recognisable.
_VARIANT_COLOURS = np.array(
    [
        [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
        [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
    ],
    dtype=np.uint8,
)
# One colour per goal / prediction mode; the true goal is drawn larger and labelled.
_GOAL_COLOURS = np.array(
    [[66, 133, 244], [255, 152, 0], [156, 39, 176], [0, 150, 136], [233, 30, 99]], dtype=np.uint8
)
_TRUE_GOAL_COLOUR = np.array([46, 204, 64], dtype=np.uint8)
# Viridis sampled at 0, 1/4, ..., 1: enough for a readable weight ramp without matplotlib.
_VIRIDIS_ANCHORS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float
)
_AGENT_COLOUR = np.array([20, 20, 20], dtype=np.uint8)
_PLAN_COLOUR = np.array([220, 20, 60], dtype=np.uint8)
_ENTITY_PART = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class RecordingConfig:
    """How much of an episode goes into a recording.

    Attributes:
        max_rollouts: at most this many rollouts per step, the highest weights (SPEC 7: 32-64
            keep files small; the episode log holds what the planner kept).
        ellipse_sigma: covariance ellipses are drawn at this many standard deviations
            (2 sigma holds ~86% of a 2-D Gaussian's mass).
        ellipse_every_steps: draw ellipses at prediction steps ``k = every - 1, 2 every - 1, ...``
            (0-based rows, i.e. every ``every * dt_s`` seconds ahead), not at all ``H``.
        ellipse_points: vertices per ellipse (the strip is closed with one more).
        heading_arrow_m: length of the heading arrow (m).
    """

    max_rollouts: int = 32
    ellipse_sigma: float = 2.0
    ellipse_every_steps: int = 5
    ellipse_points: int = 32
    heading_arrow_m: float = 0.8

    def __post_init__(self) -> None:
        if self.max_rollouts < 0:
            raise ValueError(f"max_rollouts: must be >= 0, got {self.max_rollouts}")
        check_positive("ellipse_sigma", self.ellipse_sigma)
        check_positive_int("ellipse_every_steps", self.ellipse_every_steps)
        check_positive_int("ellipse_points", self.ellipse_points)
        check_positive("heading_arrow_m", self.heading_arrow_m)


# --- names -----------------------------------------------------------------------------------


def number_name(value: float) -> str:
    """An entity-safe spelling of a number: ``2.5 -> "2p5"``, ``10.0 -> "10"``, ``-1 -> "m1"``.

    Rerun escapes ``.``, ``=`` and spaces in entity paths, and blueprint filters then no longer
    match what a reader types, so numbers are spelled without them.
    """
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"value: must be finite, got {value}")
    text = repr(value)
    if text.endswith(".0"):
        text = text[:-2]
    return text.replace("-", "m").replace("+", "").replace(".", "p")


def variant_path(planner: str, lambda_value: float) -> str:
    """The entity prefix of one ``(planner, predictability weight)`` variant, e.g. ``mppi/lambda_2p5``."""
    return check_variant(f"{planner}/lambda_{number_name(lambda_value)}")


def run_recording_path(runs_dir: str | Path, scenario: str, planner: str, lambda_value: float, seed: int) -> Path:
    """Where ``--record-all`` writes one run, e.g. ``runs/single-agent_mppi_lambda_2p5_seed_3.rrd``."""
    return Path(runs_dir) / f"{scenario}_{planner}_lambda_{number_name(lambda_value)}_seed_{int(seed)}.rrd"


def check_variant(variant: str) -> str:
    """Return ``variant`` if every ``/``-separated part is made of letters, digits, ``_`` and ``-``."""
    parts = variant.split("/")
    if not all(_ENTITY_PART.match(part) for part in parts):
        raise ValueError(
            f"variant: {variant!r} is not entity-safe; use '/'-separated parts of letters, digits, "
            "'_' and '-' (e.g. variant_path('mppi', 2.5) == 'mppi/lambda_2p5')"
        )
    return variant


# --- geometry and colour helpers (pure numpy, tested on their own) ---------------------------


def covariance_ellipse_points(
    means: np.ndarray, covariances: np.ndarray, n_sigma: float, num_points: int = 32
) -> np.ndarray:
    """Closed outlines of the ``n_sigma`` ellipses ``(p - m)^T S^-1 (p - m) = n_sigma^2``.

    ``Ellipses2D`` is axis-aligned only, so rotated ellipses are drawn as line strips from the
    eigen-decomposition ``S = V diag(l) V^T``: ``p = m + n_sigma V diag(sqrt(l)) [cos a, sin a]``.

    Args:
        means: ``(..., 2)`` centres (m).
        covariances: ``(..., 2, 2)`` symmetric positive semi-definite covariances (m^2).
        n_sigma: number of standard deviations.
        num_points: vertices per ellipse.

    Returns:
        ``(..., num_points + 1, 2)`` float32 points; the last equals the first.
    """
    means = np.asarray(means, dtype=float)
    eigenvalues, eigenvectors = np.linalg.eigh(np.asarray(covariances, dtype=float))
    # Rounding can make a zero eigenvalue slightly negative.
    semi_axes = n_sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))  # (..., 2)
    angles = np.linspace(0.0, 2.0 * np.pi, num_points + 1)
    angles[-1] = 0.0  # close exactly, not up to rounding of 2 pi
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (N + 1, 2)
    # offsets[..., n, i] = sum_j V[..., i, j] * semi_axes[..., j] * unit[n, j]
    offsets = np.einsum("...ij,...j,nj->...ni", eigenvectors, semi_axes, unit)
    return (means[..., None, :] + offsets).astype(np.float32)


def weight_colours(weights: np.ndarray) -> np.ndarray:
    """``(R,)`` non-negative weights -> ``(R, 4)`` uint8 RGBA on a viridis ramp of ``w / max(w)``.

    The best rollout is always yellow; normalising by the step's maximum keeps the ramp readable
    when the weights of one step are all tiny.
    """
    weights = np.nan_to_num(np.asarray(weights, dtype=float), nan=0.0)
    top = float(np.max(weights)) if weights.size else 0.0
    level = weights / top if top > 0.0 else np.zeros_like(weights)
    position = np.clip(level, 0.0, 1.0) * (len(_VIRIDIS_ANCHORS) - 1)
    lower = np.minimum(np.floor(position).astype(int), len(_VIRIDIS_ANCHORS) - 2)
    fraction = (position - lower)[:, None]
    rgb = (1.0 - fraction) * _VIRIDIS_ANCHORS[lower] + fraction * _VIRIDIS_ANCHORS[lower + 1]
    # Fainter for low weights, so the best rollouts stand out of the bundle.
    alpha = 60.0 + 195.0 * np.clip(level, 0.0, 1.0)
    return np.concatenate([rgb, alpha[:, None]], axis=-1).round().astype(np.uint8)


def best_rollouts(rollouts: np.ndarray, weights: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` highest-weight complete rollouts of one step, lowest weight first.

    Lowest first because later strips are drawn on top, so the best stay visible.

    Args:
        rollouts: ``(R, H + 1, 3)`` rollout states (rows padded with NaN are skipped).
        weights: ``(R,)`` importance weights.

    Returns:
        ``(K, H + 1, 2)`` float32 positions and their ``(K,)`` weights, ``K <= count``.
    """
    complete = np.all(np.isfinite(rollouts[..., :2]), axis=(-1, -2))
    candidates = np.flatnonzero(complete)
    # Stable sort: equal weights keep the planner's order, so recordings are reproducible.
    order = candidates[np.argsort(-weights[candidates], kind="stable")][:count][::-1]
    return rollouts[order, :, :2].astype(np.float32), np.asarray(weights[order], dtype=float)


def _duration_ns(times_s: np.ndarray) -> np.ndarray:
    """Simulation times as whole nanoseconds, ``timedelta64[ns]``.

    Rerun turns float seconds into nanoseconds by rounding in ``set_time`` but by truncation in
    ``TimeColumn`` (0.7 s could become 699999999 ns), so the two APIs would disagree about the
    same step. Rounding once here keeps rows and columns on the same instants.
    """
    return np.round(np.asarray(times_s, dtype=float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


# --- the recorder ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _RecordedVariant:
    """What the blueprint needs to know about one logged variant."""

    variant: str
    true_goal_name: str


class _SavingRecorder:
    """What every recorder shares: ``save`` once (subclasses own ``_stream``, ``_saved_to``, ``blueprint``)."""

    _stream: rr.RecordingStream
    _saved_to: Path | None

    def blueprint(self) -> rrb.Blueprint:
        raise NotImplementedError

    def save(self, path: str | Path) -> Path:
        """Write everything logged so far, with the default blueprint, to ``path`` (``.rrd``).

        The file is complete when this returns; the recorder is closed afterwards (the stream's
        buffer has moved into the file, a second save would write nothing).
        """
        self._check_open()
        self._saved_to = _save_stream(self._stream, path, self.blueprint())
        return self._saved_to

    def _check_open(self) -> None:
        if self._saved_to is not None:
            raise RuntimeError(f"recorder: already saved to {self._saved_to}; create a new recorder")


class EpisodeRecorder(_SavingRecorder):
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
        if not recording_id:
            raise ValueError("recording_id: must be a non-empty string")
        self.config = config if config is not None else RecordingConfig()
        self._recording_id = recording_id
        self._stream = _new_stream(recording_id)
        self._variants: list[_RecordedVariant] = []
        self._saved_to: Path | None = None

    @property
    def recording_id(self) -> str:
        return self._recording_id

    @property
    def variants(self) -> tuple[str, ...]:
        """The variants logged so far, in logging order."""
        return tuple(recorded.variant for recorded in self._variants)

    def log_single_agent_episode(self, variant: str, log: EpisodeLog, metrics: dict[str, float]) -> None:
        """Log one single-agent episode under the entity prefix ``variant``.

        Args:
            variant: entity prefix, e.g. ``variant_path("mppi", 10.0)``; unique in this recording.
            log: the episode.
            metrics: final scalar metrics of the episode (e.g. ``pa_compare.metrics``), shown once
                as a static table in dict order.
        """
        self._check_open()
        check_variant(variant)
        if variant in self.variants:
            raise ValueError(f"variant: {variant!r} is already in this recording")
        for name in log.goal_names:
            if not _ENTITY_PART.match(name):
                raise ValueError(f"goal_names: {name!r} is not entity-safe (letters, digits, '_', '-')")
        colour = _VARIANT_COLOURS[len(self._variants) % len(_VARIANT_COLOURS)]
        stream = self._stream
        _log_static_scene(stream, variant, log)
        _log_series_styles(stream, variant, log, colour)
        _log_steps(stream, variant, log, self.config)
        _send_series(stream, variant, log)
        _log_summary(stream, variant, log, metrics)
        # Cut this variant's chunks here, at a point fixed by the data rather than by a timer.
        stream.flush()
        self._variants.append(
            _RecordedVariant(variant, log.goal_names[log.true_goal_index])
        )

    def blueprint(self) -> rrb.Blueprint:
        """The default layout: one 2-D view per variant in a row, time series below.

        Everything sits in one top-level ``Vertical`` (several top-level containers would
        become tabs).
        """
        if not self._variants:
            raise ValueError("blueprint: no variant has been logged")
        scenes = [
            rrb.Spatial2DView(origin=f"/{recorded.variant}/scene", name=recorded.variant)
            for recorded in self._variants
        ]
        belief = rrb.TimeSeriesView(
            name="belief in the true goal",
            contents=[f"/{r.variant}/belief/{r.true_goal_name}" for r in self._variants],
        )
        metric_views = [
            rrb.TimeSeriesView(
                name=title, contents=[f"/{r.variant}/metrics/{metric}" for r in self._variants]
            )
            for metric, title in STEP_METRICS.items()
        ]
        summaries = rrb.Tabs(
            *[
                rrb.TextDocumentView(origin=f"/{r.variant}/summary", name=r.variant)
                for r in self._variants
            ],
            name="final metrics",
        )
        return rrb.Blueprint(
            rrb.Vertical(
                rrb.Horizontal(*scenes, name="scenes"),
                # The belief is the experiment's headline, so it gets its own pane; the per-step
                # metrics and the summaries share tabbed panes to stay legible next to it.
                rrb.Horizontal(
                    belief,
                    rrb.Tabs(*metric_views, name="per-step metrics"),
                    summaries,
                    column_shares=[2, 2, 1],
                    name="time series",
                ),
                row_shares=[3, 2],
            ),
            rrb.TimePanel(timeline="sim_time"),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
        )


def _save_stream(stream: rr.RecordingStream, path: str | Path, blueprint: rrb.Blueprint) -> Path:
    """Write ``stream``'s buffer with ``blueprint`` to ``path`` and close the file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Written beside the target and renamed once complete, so an interrupted save never leaves
    # a truncated .rrd under the final name (a resumed sweep trusts the files it finds).
    partial = path.with_name(path.stem + ".partial.rrd")
    stream.save(partial, default_blueprint=blueprint)
    stream.flush()
    # Dropping the file sink writes the footer and closes the file.
    stream.disconnect()
    os.replace(partial, path)
    return path


def _new_stream(recording_id: str) -> rr.RecordingStream:
    """A stream whose content depends only on what is logged, never on the wall clock."""
    stream = rr.RecordingStream(
        application_id=APPLICATION_ID,
        recording_id=recording_id,
        # The automatic properties carry the wall-clock start time.
        send_properties=False,
        batcher_config=_deterministic_batching(),
    )
    stream.set_log_time_enabled(False)
    stream.set_log_tick_enabled(False)
    stream.send_recording_name(recording_id)
    return stream


def _deterministic_batching() -> rr.ChunkBatcherConfig:
    """Chunk boundaries that depend on the data only.

    The default batcher also flushes on a 200 ms wall-clock tick, so two identical runs cut their
    chunks at different rows and ``rerun rrd compare`` reports different chunk counts. Without
    the tick, chunks are cut by size (deterministic) and by the explicit flush after each variant.
    """
    config = rr.ChunkBatcherConfig.NEVER()
    config.flush_num_bytes = 2 * 1024 * 1024  # the default size threshold keeps chunks bounded
    return config


# --- what one variant logs -------------------------------------------------------------------


def _world(variant: str) -> str:
    return f"{variant}/scene/world"


def _log_static_scene(stream: rr.RecordingStream, variant: str, log: EpisodeLog) -> None:
    """The y-up flip and the goals: static, they hold at every time."""
    world = _world(variant)
    stream.log(world, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
    goal_count = len(log.goal_names)
    colours = _GOAL_COLOURS[np.arange(goal_count) % len(_GOAL_COLOURS)].copy()
    colours[log.true_goal_index] = _TRUE_GOAL_COLOUR
    radii = np.full(goal_count, 0.35, dtype=np.float32)
    radii[log.true_goal_index] = 0.6
    labels = [
        f"{name} (true goal)" if index == log.true_goal_index else name
        for index, name in enumerate(log.goal_names)
    ]
    stream.log(
        f"{world}/goals",
        rr.Points2D(
            np.asarray(log.goals, dtype=np.float32), radii=radii, colors=colours, labels=labels,
            show_labels=True, draw_order=5.0,
        ),
        static=True,
    )


def _log_series_styles(
    stream: rr.RecordingStream, variant: str, log: EpisodeLog, colour: np.ndarray
) -> None:
    """Static line styles and legend names: the variant's colour in every shared plot."""
    for index, name in enumerate(log.goal_names):
        # Within a variant the goals are told apart by the goal palette; the true goal's line
        # uses the variant colour because that is the one the shared belief view shows.
        goal_colour = colour if index == log.true_goal_index else _GOAL_COLOURS[index % len(_GOAL_COLOURS)]
        stream.log(
            f"{variant}/belief/{name}",
            rr.SeriesLines(colors=goal_colour, widths=2.0, names=f"{variant} P({name})"),
            static=True,
        )
    for metric in STEP_METRICS:
        stream.log(
            f"{variant}/metrics/{metric}",
            rr.SeriesLines(colors=colour, widths=2.0, names=variant),
            static=True,
        )


def _ui(points: float) -> np.ndarray:
    """A line radius in UI points: it stays readable at any zoom of a 20 m scene."""
    return rr.components.Radius.ui_points(points)


def _set_step(stream: rr.RecordingStream, step: int, time_ns: np.timedelta64) -> None:
    stream.set_time("step", sequence=step)
    stream.set_time("sim_time", duration=time_ns)


def _log_steps(
    stream: rr.RecordingStream, variant: str, log: EpisodeLog, config: RecordingConfig
) -> None:
    """Per step: where the agent is and has been, and what it planned and predicted."""
    world = _world(variant)
    times_ns = _duration_ns(log.times_s)
    positions = np.asarray(log.states[:, :2], dtype=np.float32)  # (T + 1, 2)
    headings = np.asarray(log.states[:, 2], dtype=float)
    for step in range(log.num_steps + 1):
        _set_step(stream, step, times_ns[step])
        stream.log(
            f"{world}/executed",
            rr.LineStrips2D([positions[: step + 1]], colors=_AGENT_COLOUR, radii=_ui(1.5), draw_order=4.0),
        )
        stream.log(
            f"{world}/position",
            rr.Points2D(positions[step : step + 1], colors=_AGENT_COLOUR, radii=0.25, draw_order=6.0),
        )
        direction = config.heading_arrow_m * np.array([[np.cos(headings[step]), np.sin(headings[step])]])
        stream.log(
            f"{world}/heading",
            rr.Arrows2D(
                origins=positions[step : step + 1],
                vectors=direction.astype(np.float32),
                colors=_AGENT_COLOUR,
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


def _log_plan(
    stream: rr.RecordingStream, world: str, log: EpisodeLog, step: int, config: RecordingConfig
) -> None:
    """The plan of ``step`` and its best rollouts coloured by weight."""
    plan = np.asarray(log.plan_states[step, :, :2], dtype=np.float32)  # (H + 1, 2)
    stream.log(
        f"{world}/plan",
        rr.LineStrips2D([plan], colors=_PLAN_COLOUR, radii=_ui(2.0), draw_order=3.0),
    )
    if config.max_rollouts == 0 or log.rollouts.shape[1] == 0:
        return
    strips, weights = best_rollouts(log.rollouts[step], log.rollout_weights[step], config.max_rollouts)
    stream.log(
        f"{world}/rollouts",
        rr.LineStrips2D(strips, colors=weight_colours(weights), radii=_ui(0.75), draw_order=1.0),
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
        base = _GOAL_COLOURS[goal % len(_GOAL_COLOURS)]
        weight = float(np.clip(weights[0, goal], 0.0, 1.0))
        stream.log(
            f"{world}/prediction/{name}/mean",
            rr.LineStrips2D(
                [means[:, goal].astype(np.float32)],
                colors=_with_alpha(base, 0.2 + 0.8 * weight),
                radii=_ui(0.5 + 3.5 * weight),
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
                colors=np.stack([_with_alpha(base, alpha) for alpha in alphas]),
                radii=_ui(1.0),
                draw_order=2.0,
            ),
        )


def _with_alpha(rgb: np.ndarray, alpha: float) -> np.ndarray:
    """``(3,)`` uint8 colour with opacity ``alpha`` in [0, 1] -> ``(4,)`` uint8."""
    return np.append(rgb, np.uint8(round(255 * alpha))).astype(np.uint8)


def _send_series(stream: rr.RecordingStream, variant: str, log: EpisodeLog) -> None:
    """The single-agent episode's time series: beliefs and per-step metrics."""
    steps = np.arange(log.num_steps + 1)
    times_ns = _duration_ns(log.times_s)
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
    ]
    _send_columns(stream, variant, series, times_ns)


def _send_columns(stream: rr.RecordingStream, variant: str, series: list, times_ns: np.ndarray) -> None:
    """Send ``(name, steps, values)`` series column-wise under ``variant``: one chunk each instead
    of one log call per step, on both timelines (``times_ns`` indexed by step)."""
    for name, series_steps, values in series:
        if series_steps.size == 0:
            continue
        stream.send_columns(
            f"{variant}/{name}",
            indexes=[
                rr.TimeColumn("step", sequence=series_steps),
                rr.TimeColumn("sim_time", duration=times_ns[series_steps]),
            ],
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        )


def _log_summary(
    stream: rr.RecordingStream, variant: str, log: EpisodeLog, metrics: dict[str, float]
) -> None:
    """The episode's final metrics as one static markdown table, in the dict's order."""
    lines = [
        f"### {variant}",
        "",
        f"{log.num_steps} steps of {log.dt_s:g} s, true goal {log.goal_names[log.true_goal_index]}, "
        f"reached: {'yes' if log.reached_goal else 'no'}",
        "",
        "| metric | value |",
        "|---|---|",
        *[f"| {name} | {float(value):.6g} |" for name, value in metrics.items()],
    ]
    document = rr.TextDocument("\n".join(lines), media_type="text/markdown")
    stream.log(f"{variant}/summary", document, static=True)


# --- multi-agent episodes (swapping tasks) ----------------------------------------------------
#
# Entity layout of one multi-agent variant ``V`` (e.g. ``swap-sym/mppi/lambda_2p5``)::
#
#     V/scene/world                              static y-up flip
#     V/scene/world/goals                        static: every agent's goal, in its colour
#     V/scene/world/agents/<i>/executed          executed path so far               steps 0..T
#     V/scene/world/agents/<i>/body              disc of the agent's radius          steps 0..T
#     V/scene/world/agents/<i>/heading           heading arrow                       steps 0..T
#     V/scene/world/agents/<i>/plan              agent i's MPPI plan                 steps 0..T-1
#     V/scene/world/agents/<i>/rollouts          its best rollouts                   steps 0..T-1
#     V/scene/world/game/<i>/mean                the game's prediction of agent i    steps 0..T-1
#     V/scene/world/game/<i>/ellipses            its covariance ellipses             steps 0..T-1
#     V/scene/world/passing                      close pairs linked, coloured by the side the game
#                                                predicts they pass on (green: counter-clockwise,
#                                                orange: clockwise)                  steps 0..T-1
#     V/metrics/min_separation_m, V/metrics/speed/<i>, V/metrics/game_iterations     time series
#     V/summary                                  static markdown: metrics and the sides actually passed

_CCW_COLOUR = np.array([46, 160, 67], dtype=np.uint8)
_CW_COLOUR = np.array([255, 127, 14], dtype=np.uint8)
PASSING_LINK_RANGE_M = 5.0  # pairs closer than this are linked in the passing view

MULTI_AGENT_SERIES: dict[str, str] = {
    "min_separation_m": "minimum pair distance (m)",
    "speed": "speed v (m/s)",
    "game_iterations": "game solver iterations",
}


def predicted_pair_turns(game_states: np.ndarray) -> np.ndarray:
    """``(P,)`` signed rotation (rad) of each pair's predicted relative vector over the game horizon.

    Args:
        game_states: ``(N, H + 1, 3)`` one step's equilibrium. Pairs ``i < j`` in lexicographic order.
    """
    first, second = np.triu_indices(game_states.shape[0], k=1)
    return total_turn(game_states[second, :, :2] - game_states[first, :, :2])  # (P, H + 1, 2) -> (P,)


class MultiAgentRecorder(_SavingRecorder):
    """One ``.rrd`` holding multi-agent episodes, one entity prefix per variant.

    Example::

        recorder = MultiAgentRecorder("swap-sym_lambda_2p5")
        recorder.log_multi_agent_episode("swap-sym/mppi/lambda_2p5", log, metrics)
        recorder.save("recordings/swap/swap-sym_lambda_2p5.rrd")
    """

    def __init__(self, recording_id: str, config: RecordingConfig | None = None) -> None:
        if not recording_id:
            raise ValueError("recording_id: must be a non-empty string")
        self.config = config if config is not None else RecordingConfig(max_rollouts=8)
        self._stream = _new_stream(recording_id)
        self._variants: list[tuple[str, int]] = []
        self._saved_to: Path | None = None

    @property
    def variants(self) -> tuple[str, ...]:
        return tuple(variant for variant, _ in self._variants)

    def log_multi_agent_episode(self, variant: str, log, metrics: dict[str, float]) -> None:
        """Log one ``MultiAgentEpisodeLog`` under ``variant`` (unique in this recording)."""
        self._check_open()
        check_variant(variant)
        if variant in self.variants:
            raise ValueError(f"variant: {variant!r} is already in this recording")
        stream = self._stream
        world = _world(variant)
        colours = _VARIANT_COLOURS[np.arange(log.num_agents) % len(_VARIANT_COLOURS)]
        stream.log(world, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        stream.log(
            f"{world}/goals",
            rr.Points2D(np.asarray(log.goals, np.float32), radii=0.3, colors=colours,
                        labels=[f"goal {i}" for i in range(log.num_agents)], show_labels=True, draw_order=5.0),
            static=True,
        )
        for agent in range(log.num_agents):
            stream.log(f"{variant}/metrics/speed/{agent}",
                       rr.SeriesLines(colors=colours[agent], widths=2.0, names=f"agent {agent}"), static=True)
        _log_multi_steps(stream, world, log, colours, self.config)
        _send_multi_series(stream, variant, log)
        _log_multi_summary(stream, variant, log, metrics)
        stream.flush()
        self._variants.append((variant, log.num_agents))

    def blueprint(self) -> rrb.Blueprint:
        if not self._variants:
            raise ValueError("blueprint: no variant has been logged")
        scenes = [rrb.Spatial2DView(origin=f"/{variant}/scene", name=variant) for variant, _ in self._variants]
        series = [
            rrb.TimeSeriesView(name=title, contents=[f"/{variant}/metrics/{name}/**" if name == "speed"
                                                     else f"/{variant}/metrics/{name}" for variant, _ in self._variants])
            for name, title in MULTI_AGENT_SERIES.items()
        ]
        summaries = rrb.Tabs(*[rrb.TextDocumentView(origin=f"/{variant}/summary", name=variant)
                               for variant, _ in self._variants], name="final metrics")
        return rrb.Blueprint(
            rrb.Vertical(
                rrb.Horizontal(*scenes, name="scenes"),
                rrb.Horizontal(rrb.Tabs(*series, name="per-step metrics"), summaries, column_shares=[2, 1]),
                row_shares=[3, 2],
            ),
            rrb.TimePanel(timeline="sim_time"),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
        )

def _log_multi_steps(stream, world: str, log, colours: np.ndarray, config: RecordingConfig) -> None:
    """Per step: bodies, paths, plans, rollouts, the shared game prediction and the passing links."""
    times_ns = _duration_ns(log.times_s)
    positions = np.asarray(log.states[..., :2], dtype=np.float32)  # (T + 1, N, 2)
    first, second = np.triu_indices(log.num_agents, k=1)
    horizon = log.game_states.shape[2] - 1
    rows = np.arange(config.ellipse_every_steps - 1, horizon, config.ellipse_every_steps)
    covariance = log.game_prediction_std_m**2 * np.eye(2)
    for step in range(log.num_steps + 1):
        _set_step(stream, step, times_ns[step])
        for agent in range(log.num_agents):
            base = f"{world}/agents/{agent}"
            colour = colours[agent]
            stream.log(f"{base}/executed", rr.LineStrips2D([positions[: step + 1, agent]], colors=colour,
                                                          radii=_ui(1.5), draw_order=4.0))
            stream.log(f"{base}/body", rr.Points2D(positions[step, agent][None], radii=log.agent_radius_m,
                                                  colors=_with_alpha(colour, 0.6), labels=[str(agent)], draw_order=6.0))
            heading = log.states[step, agent, 2]
            stream.log(f"{base}/heading", rr.Arrows2D(
                origins=positions[step, agent][None],
                vectors=(config.heading_arrow_m * np.array([[np.cos(heading), np.sin(heading)]])).astype(np.float32),
                colors=colour, draw_order=6.0))
            if step == log.num_steps:
                continue
            stream.log(f"{base}/plan", rr.LineStrips2D([log.plan_states[step, agent, :, :2].astype(np.float32)],
                                                      colors=_PLAN_COLOUR, radii=_ui(1.5), draw_order=3.0))
            if config.max_rollouts and log.rollouts.shape[2]:
                strips, weights = best_rollouts(log.rollouts[step, agent], log.rollout_weights[step, agent],
                                                config.max_rollouts)
                stream.log(f"{base}/rollouts", rr.LineStrips2D(strips, colors=weight_colours(weights),
                                                              radii=_ui(0.5), draw_order=1.0))
            means = log.game_states[step, agent, 1:, :2]
            stream.log(f"{world}/game/{agent}/mean", rr.LineStrips2D([means.astype(np.float32)],
                                                                    colors=_with_alpha(colour, 0.9), radii=_ui(3.0),
                                                                    draw_order=2.0))
            outlines = covariance_ellipse_points(means[rows], np.broadcast_to(covariance, (rows.size, 2, 2)),
                                                 config.ellipse_sigma, config.ellipse_points)
            stream.log(f"{world}/game/{agent}/ellipses", rr.LineStrips2D(outlines, colors=_with_alpha(colour, 0.5),
                                                                        radii=_ui(1.0), draw_order=2.0))
        if step == log.num_steps:
            continue
        gaps = np.linalg.norm(positions[step, first] - positions[step, second], axis=-1)
        close = np.flatnonzero(gaps < PASSING_LINK_RANGE_M)
        turns = predicted_pair_turns(log.game_states[step])
        links = np.stack([positions[step, first[close]], positions[step, second[close]]], axis=1)
        link_colours = np.where((turns[close] >= 0)[:, None], _CCW_COLOUR, _CW_COLOUR)
        labels = ["CCW" if turns[p] >= 0 else "CW" for p in close]
        stream.log(f"{world}/passing", rr.LineStrips2D(links, colors=link_colours, radii=_ui(2.5), labels=labels,
                                                       draw_order=5.0))
    stream.reset_time()


def _send_multi_series(stream, variant: str, log) -> None:
    steps = np.arange(log.num_steps + 1)
    times_ns = _duration_ns(log.times_s)
    series = [("metrics/min_separation_m", steps, np.min(pair_distances(log), axis=1)),
              ("metrics/game_iterations", steps[:-1], log.game_iterations.astype(np.float64))]
    series += [(f"metrics/speed/{agent}", steps[:-1], log.controls[:, agent, 0]) for agent in range(log.num_agents)]
    _send_columns(stream, variant, series, times_ns)


def _log_multi_summary(stream, variant: str, log, metrics: dict[str, float]) -> None:
    first, second = np.triu_indices(log.num_agents, k=1)
    sides = []
    for pair, winding in enumerate(pair_windings(log)):
        side = ("counter-clockwise" if winding > 0 else "clockwise") if abs(winding) > PASSING_WINDING_RAD else "did not pass"
        sides.append(f"| {first[pair]}-{second[pair]} | {winding:+.2f} | {side} |")
    arrived = ", ".join(f"{agent}: {log.dt_s * step:.1f} s" if step >= 0 else f"{agent}: never"
                        for agent, step in enumerate(log.arrival_steps))
    lines = [
        f"### {variant}", "", f"{log.num_steps} steps of {log.dt_s:g} s; arrivals {arrived}", "",
        "| metric | value |", "|---|---|", *[f"| {name} | {float(value):.6g} |" for name, value in metrics.items()],
        "", "Passing side per pair (total rotation of the relative vector, rad):", "",
        "| pair | rotation | side |", "|---|---|---|", *sides,
    ]
    stream.log(f"{variant}/summary", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)


# --- road episodes (t-junction, lane merge) ---------------------------------------------------
#
# Entity layout of one road variant ``V`` (e.g. ``t-junction/mppi/lambda_2p5``, see ``experiment_runner.variant_entity``
# in ``pa_compare.episodes_road``); ``<name>`` is a vehicle's name (``main``, ``minor``...)::
#
#     V/scene/world                                  static y-up flip
#     V/scene/world/road/boundaries                  static: every lane's left and right boundary
#     V/scene/world/road/centre_lines                static: every lane's centre line, labelled by lane id
#     V/scene/world/road/conflicts                   static: the predictor's conflict points
#     V/scene/world/vehicles/<name>/reference        static: the vehicle's reference path
#     V/scene/world/vehicles/<name>/goal             static: where it has arrived (goal progress)
#     V/scene/world/vehicles/<name>/footprint        closed outline of its box (corners)  steps 0..T
#     V/scene/world/vehicles/<name>/body             translucent fill of the box            steps 0..T
#     V/scene/world/vehicles/<name>/heading          heading arrow from the centre         steps 0..T
#     V/scene/world/vehicles/<name>/executed         executed path so far                  steps 0..T
#     V/scene/world/vehicles/<name>/plan             its MPPI plan                         steps 0..T-1
#     V/scene/world/vehicles/<name>/rollouts         its best rollouts, faint              steps 0..T-1
#     V/scene/world/prediction/<name>/mean           the shared model's merged Gaussian    steps 0..T-1
#     V/scene/world/prediction/<name>/ellipses       its covariance ellipses               steps 0..T-1
#     V/scene/world/prediction/<name>/go, .../yield  the two modes' means before merging   steps 0..T-1
#     V/metrics/<series>/<name>                      ROAD_SERIES time series per vehicle
#     V/summary                                      static markdown: metrics, arrivals, conflicts
#     V/planner_status                               text log, only for steps with a status not "ok"
#
# Per-step entities are sent column-wise and carry their style (colour, radius, label) as one static
# row. Boxes are closed ``LineStrips2D`` of the footprint corners because ``Boxes2D`` has no rotation
# in Rerun 0.41 (rerun-io/rerun#3247) and draws outlines only.

#: Per-vehicle series under ``V/metrics/<series>/<vehicle>`` and their titles, in blueprint order.
ROAD_SERIES: dict[str, str] = {
    "speed_mps": "speed (m/s)",
    "go_weight": "predicted go weight",
    "acceleration_mps2": "acceleration (m/s^2)",
    "yaw_rate_radps": "yaw rate (rad/s)",
    "plan_cost": "planned cost",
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


# Shade of each variant's vehicle colours, by logging order: > 0 toward white, < 0 toward black.
_VARIANT_SHADES = (0.0, 0.5, -0.35, 0.75, -0.55)


def vehicle_colours(count: int, variant_index: int = 0) -> np.ndarray:
    """``(count, 3)`` uint8: one Tableau colour per vehicle, in a lighter or darker shade per variant.

    Vehicles keep their hue in every variant (the first vehicle is blue everywhere); the shade tells
    the variants apart in the shared time-series views.
    """
    base = _VARIANT_COLOURS[np.arange(count) % len(_VARIANT_COLOURS)].astype(float)
    shade = _VARIANT_SHADES[variant_index % len(_VARIANT_SHADES)]
    target = 255.0 if shade > 0 else 0.0
    return np.round(base + abs(shade) * (target - base)).astype(np.uint8)


def footprint_outlines(corners: np.ndarray) -> np.ndarray:
    """``(..., 4, 2)`` box corners -> ``(..., 5, 2)`` float32 closed outlines (first corner repeated)."""
    corners = np.asarray(corners)
    return np.concatenate([corners, corners[..., :1, :]], axis=-2).astype(np.float32)


def footprint_fill_strips(states: np.ndarray, length_m: float, width_m: float) -> tuple[np.ndarray, float]:
    """Two-point strips along each body axis that, drawn with radius ``width / 2``, fill the box.

    The strip runs between the points ``width / 2`` inside the rear and the front bumper, so its
    round caps end at the bumpers (for a box longer than wide).

    Args:
        states: ``(..., 5)`` bicycle states (position and yaw are used).

    Returns:
        ``(..., 2, 2)`` float32 strips and the radius (m).
    """
    radius = 0.5 * width_m
    reach = max(0.5 * length_m - radius, 0.0)
    yaw = states[..., 2]
    axis = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    centre = states[..., :2]
    return np.stack([centre - reach * axis, centre + reach * axis], axis=-2).astype(np.float32), float(radius)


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
class _RoadVariant:
    """What the road blueprint needs to know about one logged variant: its name, scenario and frame (m)."""

    variant: str
    scenario: str
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]


class RoadRecorder(_SavingRecorder):
    """One ``.rrd`` holding road episodes (``RoadEpisodeLog``), one entity prefix per variant.

    Example::

        recorder = RoadRecorder("t-junction_lambda_2p5")
        recorder.log_road_episode("t-junction/mppi/lambda_2p5", log, metrics)
        recorder.save("recordings/road/t-junction_lambda_2p5.rrd")
    """

    def __init__(self, recording_id: str, config: RoadRecordingConfig | None = None) -> None:
        """Create the stream; nothing is written until ``save``.

        Args:
            recording_id: a fixed string, so the same inputs give the same recording.
            config: what to draw; defaults to ``RoadRecordingConfig()``.
        """
        if not recording_id:
            raise ValueError("recording_id: must be a non-empty string")
        self.config = config if config is not None else RoadRecordingConfig()
        self._stream = _new_stream(recording_id)
        self._variants: list[_RoadVariant] = []
        self._saved_to: Path | None = None

    @property
    def variants(self) -> tuple[str, ...]:
        return tuple(recorded.variant for recorded in self._variants)

    def log_road_episode(self, variant: str, log: RoadEpisodeLog, metrics: dict[str, float]) -> None:
        """Log one ``RoadEpisodeLog`` under ``variant`` (unique in this recording).

        Args:
            variant: entity prefix, e.g. ``"t-junction/mppi/lambda_2p5"``.
            log: the episode.
            metrics: final scalar metrics shown once as a static table (leave wall-clock ones out:
                they would make two recordings of the same episode differ).
        """
        self._check_open()
        check_variant(variant)
        if variant in self.variants:
            raise ValueError(f"variant: {variant!r} is already in this recording")
        for name in log.vehicle_names:
            if not _ENTITY_PART.match(name):
                raise ValueError(f"vehicle_names: {name!r} is not entity-safe (letters, digits, '_', '-')")
        stream = self._stream
        # Each scene shows one variant: base colours there; shades tell variants apart in the shared plots.
        colours = vehicle_colours(log.num_vehicles)
        series_colours = vehicle_colours(log.num_vehicles, len(self._variants))
        _log_road_static(stream, variant, log, colours)
        for metric in ROAD_SERIES:
            for vehicle, name in enumerate(log.vehicle_names):
                stream.log(f"{variant}/metrics/{metric}/{name}",
                           rr.SeriesLines(colors=series_colours[vehicle], widths=2.0, names=f"{variant} {name}"),
                           static=True)
        _log_road_steps(stream, variant, log, colours, self.config)
        _send_road_series(stream, variant, log)
        _log_road_summary(stream, variant, log, metrics)
        # Cut this variant's chunks here, at a point fixed by the data rather than by a timer.
        stream.flush()
        self._variants.append(_RoadVariant(variant, log.scenario, *road_view_bounds(log)))

    def blueprint(self) -> rrb.Blueprint:
        """One 2-D view per variant side by side (framed on its vehicles), time series and summaries below."""
        if not self._variants:
            raise ValueError("blueprint: no variant has been logged")
        # Variants of one scenario share one frame, so the views compare at the same scale.
        frames: dict[str, tuple[float, float, float, float]] = {}
        for r in self._variants:
            x0, x1, y0, y1 = frames.get(r.scenario, (*r.x_range_m, *r.y_range_m))
            frames[r.scenario] = (min(x0, r.x_range_m[0]), max(x1, r.x_range_m[1]),
                                  min(y0, r.y_range_m[0]), max(y1, r.y_range_m[1]))
        scenes = []
        for r in self._variants:
            x0, x1, y0, y1 = frames[r.scenario]
            # The view's frame is the flipped one (y down): world y in [a, b] is view y in [-b, -a].
            bounds = rrb.VisualBounds2D(x_range=(x0, x1), y_range=(-y1, -y0))
            scenes.append(rrb.Spatial2DView(origin=f"/{r.variant}/scene", name=r.variant, visual_bounds=bounds))
        series = [
            rrb.TimeSeriesView(name=title, contents=[f"/{r.variant}/metrics/{metric}/**" for r in self._variants])
            for metric, title in ROAD_SERIES.items()
        ]
        summaries = rrb.Tabs(*[rrb.TextDocumentView(origin=f"/{r.variant}/summary", name=r.variant)
                               for r in self._variants], name="final metrics")
        return rrb.Blueprint(
            rrb.Vertical(
                rrb.Horizontal(*scenes, name="scenes"),
                # Speed shows a deadlock at a glance, so it gets its own pane.
                rrb.Horizontal(series[0], rrb.Tabs(*series[1:], name="per-step series"), summaries,
                               column_shares=[2, 2, 1], name="time series"),
                row_shares=[3, 2],
            ),
            # Collapsed: the slider and play controls stay, the per-entity rows (many here) do not.
            rrb.TimePanel(timeline="sim_time", state="collapsed"),
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
        )


def _log_road_static(stream: rr.RecordingStream, variant: str, log: RoadEpisodeLog, colours: np.ndarray) -> None:
    """The flip, the lanes, the conflict points and each vehicle's reference path and goal: once, static."""
    world = _world(variant)
    stream.log(world, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
    lanes = log.network.lanes
    boundaries = [np.asarray(side, dtype=np.float32) for lane in lanes for side in (lane.left, lane.right)]
    stream.log(f"{world}/road/boundaries",
               rr.LineStrips2D(boundaries, colors=_ROAD_BOUNDARY_COLOUR, radii=_ui(1.5), draw_order=0.0), static=True)
    stream.log(f"{world}/road/centre_lines",
               rr.LineStrips2D([np.asarray(lane.centre.vertices, dtype=np.float32) for lane in lanes],
                               colors=_ROAD_CENTRE_COLOUR, radii=_ui(0.5), labels=[f"lane {lane.lane_id}" for lane in lanes],
                               show_labels=False, draw_order=0.5),
               static=True)
    if log.conflicts:
        points = [Polyline(log.reference_paths[first]).pose_at(np.array(first_s))[0]
                  for first, _, first_s, _ in log.conflicts]
        labels = [f"conflict {log.vehicle_names[first]}-{log.vehicle_names[second]}"
                  for first, second, _, _ in log.conflicts]
        stream.log(f"{world}/road/conflicts",
                   rr.Points2D(np.asarray(points, dtype=np.float32), radii=0.6, colors=_CONFLICT_COLOUR, labels=labels,
                               show_labels=False, draw_order=5.0),
                   static=True)
    for vehicle, name in enumerate(log.vehicle_names):
        path = Polyline(log.reference_paths[vehicle])
        base = f"{world}/vehicles/{name}"
        stream.log(f"{base}/reference",
                   rr.LineStrips2D([path.vertices.astype(np.float32)], colors=_with_alpha(colours[vehicle], 0.35),
                                   radii=_ui(1.0), draw_order=1.0),
                   static=True)
        goal, _ = path.pose_at(np.array(log.goal_progress_m[vehicle]))
        stream.log(f"{base}/goal",
                   rr.Points2D(np.asarray(goal, np.float32)[None], radii=0.8, colors=colours[vehicle],
                               labels=[f"goal {name}"], show_labels=True, draw_order=5.0),
                   static=True)


def _log_road_steps(stream: rr.RecordingStream, variant: str, log: RoadEpisodeLog, colours: np.ndarray,
                    config: RoadRecordingConfig) -> None:
    """Per vehicle: footprints, headings and paths (steps 0..T), plans, rollouts and predictions (0..T-1).

    Sent column-wise, one ``send_columns`` per entity (a log call per step and entity costs ~0.5 ms,
    which made recording a 15 s episode as slow as simulating it); what does not change over time
    (colours, radii, labels) is logged once as static data of the same entity.
    """
    world = _world(variant)
    times_ns = _duration_ns(log.times_s)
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
        send(f"{base}/footprint", strips, state_steps,
             strips.from_fields(colors=colour, radii=_ui(1.25), labels=[name], show_labels=True, draw_order=6.0),
             strips=list(outlines[:, vehicle]))
        # 2-D views have no filled polygons: a strip as wide as the car fills the box (round ends inside it).
        send(f"{base}/body", strips, state_steps,
             strips.from_fields(colors=_with_alpha(colour, 0.45), radii=body_radius_m, draw_order=5.5),
             strips=list(bodies[:, vehicle]))
        send(f"{base}/heading", rr.Arrows2D, state_steps,
             rr.Arrows2D.from_fields(colors=colour, radii=_ui(1.0), draw_order=6.0),
             origins=positions[:, vehicle], vectors=arrows[:, vehicle])
        send(f"{base}/executed", strips, state_steps, strips.from_fields(colors=colour, radii=_ui(1.5), draw_order=4.0),
             strips=[positions[: step + 1, vehicle] for step in state_steps])
        send(f"{base}/plan", strips, plan_steps, strips.from_fields(colors=_PLAN_COLOUR, radii=_ui(2.0), draw_order=3.0),
             strips=list(log.plan_states[:, vehicle, :, :2].astype(np.float32)))
        if config.max_rollouts and log.rollouts.shape[2]:
            best = [best_rollouts(log.rollouts[step, vehicle], log.rollout_weights[step, vehicle], config.max_rollouts)[0]
                    for step in plan_steps]
            send(f"{base}/rollouts", strips, plan_steps,
                 strips.from_fields(colors=_with_alpha(colour, 0.25), radii=_ui(0.5), draw_order=1.5),
                 lengths=[len(b) for b in best], strips=[strip for b in best for strip in b])
        prediction = f"{world}/prediction/{name}"
        send(f"{prediction}/mean", strips, plan_steps,
             strips.from_fields(colors=_with_alpha(colour, 0.9), radii=_ui(3.0), draw_order=2.0),
             strips=list(log.prediction_means[:, vehicle].astype(np.float32)))
        ellipses = covariance_ellipse_points(log.prediction_means[:, vehicle, rows],
                                             log.prediction_covariances[:, vehicle, rows],
                                             config.ellipse_sigma, config.ellipse_points)  # (T, E, P + 1, 2)
        send(f"{prediction}/ellipses", strips, plan_steps,
             strips.from_fields(colors=_with_alpha(colour, 0.6), radii=_ui(1.0), draw_order=2.0),
             lengths=[rows.size] * log.num_steps, strips=list(ellipses.reshape(-1, *ellipses.shape[-2:])))
        if config.prediction_modes:
            go_weight = np.clip(log.go_weights[:, vehicle], 0.0, 1.0)
            for mode, (label, weight) in enumerate((("go", go_weight), ("yield", 1.0 - go_weight))):
                # Opacity follows the mode's weight, so the mode the model believes in stands out.
                send(f"{prediction}/{label}", strips, plan_steps,
                     strips.from_fields(radii=_ui(1.0), labels=[label], show_labels=False, draw_order=1.8),
                     strips=list(log.mode_means[:, vehicle, mode].astype(np.float32)),
                     colors=np.stack([_with_alpha(colour, 0.15 + 0.5 * w) for w in weight]))
    for step in plan_steps:
        if any(status != "ok" for status in log.plan_statuses[step]):
            _set_step(stream, int(step), times_ns[step])
            text = ", ".join(f"{name}: {status}" for name, status in zip(log.vehicle_names, log.plan_statuses[step])
                             if status != "ok")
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
    }
    series = [(f"metrics/{metric}/{name}", values[metric][0], values[metric][1][:, vehicle])
              for metric in ROAD_SERIES for vehicle, name in enumerate(log.vehicle_names)]
    _send_columns(stream, variant, series, _duration_ns(log.times_s))


def _log_road_summary(stream: rr.RecordingStream, variant: str, log: RoadEpisodeLog, metrics: dict[str, float]) -> None:
    """The final metrics, each vehicle's arrival and the conflict points, as one static markdown document."""
    arrivals = ", ".join(f"{name}: {log.dt_s * step:.1f} s" if step >= 0 else f"{name}: not arrived"
                         for name, step in zip(log.vehicle_names, log.arrival_steps))
    priority = ", ".join(name for name, flag in zip(log.vehicle_names, log.has_priority) if flag) or "none"
    conflicts = [f"| {log.vehicle_names[a]} at {sa:.1f} m | {log.vehicle_names[b]} at {sb:.1f} m |"
                 for a, b, sa, sb in log.conflicts]
    lines = [
        f"### {variant}", "",
        f"{log.scenario}: {log.num_steps} steps of {log.dt_s:g} s; right of way: {priority}; arrivals: {arrivals}", "",
        "| metric | value |", "|---|---|", *[f"| {name} | {float(value):.6g} |" for name, value in metrics.items()],
    ]
    if conflicts:
        lines += ["", "Conflict points (arc length on each reference path):", "", "| vehicle | vehicle |", "|---|---|",
                  *conflicts]
    stream.log(f"{variant}/summary", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)
