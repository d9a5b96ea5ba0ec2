"""What every family recorder shares: variants logged once each into one stream, their series styles
and summary documents, and the default blueprint's layout.

The layout (``VariantRecorder._layout``, ``variants_blueprint``): one 2-D view per variant side by side
on top (``scene_views``), below it the family's time-series panes and a tab per variant with its final
metrics (``summary_tabs``), the time, blueprint and selection panels around them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pa_compare.core.naming import ENTITY_PART, check_variant
from pa_compare.recording.stream import RecordingConfig, SavingRecorder, new_stream


@dataclass(frozen=True)
class LoggedVariant:
    """One variant a recorder has logged (families extend it with what their blueprint needs).

    Attributes:
        variant: its entity prefix, e.g. ``swap-sym/mppi/lambda_2p5``.
    """

    variant: str


class VariantRecorder(SavingRecorder):
    """A ``SavingRecorder`` of any number of variants, each logged once under its own entity prefix.

    Subclasses log their episodes: ``_start_variant`` before a variant's data, then append its
    ``LoggedVariant`` to ``_variants`` once it is logged, and build ``blueprint`` with ``_layout``.
    """

    def __init__(self, recording_id: str, config: RecordingConfig) -> None:
        """Create the stream; nothing is spawned, served or written until ``save``.

        Args:
            recording_id: the recording's id; a fixed string (e.g. ``"single-agent"``) so the same
                inputs give the same recording.
            config: what to draw.
        """
        if not recording_id:
            raise ValueError("recording_id: must be a non-empty string")
        self.config = config
        self._recording_id = recording_id
        self._stream = new_stream(recording_id)
        self._variants: list[LoggedVariant] = []
        self._saved_to: Path | None = None

    @property
    def recording_id(self) -> str:
        return self._recording_id

    @property
    def variants(self) -> tuple[str, ...]:
        """The variants logged so far, in logging order."""
        return tuple(recorded.variant for recorded in self._variants)

    def _start_variant(self, variant: str) -> None:
        """Refuse ``variant`` if the recorder is saved, the name is not entity-safe, or it is logged already."""
        self._check_open()
        check_variant(variant)
        if variant in self.variants:
            raise ValueError(f"variant: {variant!r} is already in this recording")

    def _layout(
        self,
        panes: Sequence[rrb.Container | rrb.View],
        pane_shares: Sequence[float],
        *,
        bounds: Sequence[rrb.VisualBounds2D | None] | None = None,
        name: str | None = None,
        time_panel: str | None = None,
    ) -> rrb.Blueprint:
        """``variants_blueprint`` of the logged variants, their scenes framed by ``bounds`` (one per
        variant, or ``None``); ``ValueError`` before any variant is logged."""
        if not self._variants:
            raise ValueError("blueprint: no variant has been logged")
        scenes = scene_views(self.variants, bounds)
        return variants_blueprint(self.variants, scenes, panes, pane_shares, name=name, time_panel=time_panel)


def check_names(field: str, names: Iterable[str]) -> None:
    """``ValueError`` naming ``field`` unless every name can be one part of an entity path."""
    for name in names:
        if not ENTITY_PART.match(name):
            raise ValueError(f"{field}: {name!r} is not entity-safe (letters, digits, '_', '-')")


def log_series_style(stream: rr.RecordingStream, entity: str, colour: np.ndarray, name: str) -> None:
    """The static line style of the series at ``entity``: its ``(3,)`` uint8 colour and legend name."""
    stream.log(entity, rr.SeriesLines(colors=colour, widths=2.0, names=name), static=True)


def log_summary(
    stream: rr.RecordingStream,
    variant: str,
    description: str,
    metrics: Mapping[str, float],
    more: Sequence[str] = (),
) -> None:
    """``variant/summary``: one static markdown document, the variant's name, ``description``, the
    final ``metrics`` as a table in dict order, then the lines ``more``."""
    lines = [
        f"### {variant}",
        "",
        description,
        "",
        "| metric | value |",
        "|---|---|",
        *[f"| {name} | {float(value):.6g} |" for name, value in metrics.items()],
        *more,
    ]
    stream.log(f"{variant}/summary", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)


def scene_views(
    variants: Sequence[str], bounds: Sequence[rrb.VisualBounds2D | None] | None = None
) -> list[rrb.Spatial2DView]:
    """One 2-D view per variant, on ``V/scene`` (a view ignores a transform on its own origin, so the
    y-up flip sits on its child ``V/scene/world``), optionally framed by ``bounds`` (one per variant)."""
    frames = bounds if bounds is not None else [None] * len(variants)
    return [
        rrb.Spatial2DView(origin=f"/{variant}/scene", name=variant, visual_bounds=frame)
        for variant, frame in zip(variants, frames, strict=True)
    ]


def summary_tabs(variants: Sequence[str]) -> rrb.Tabs:
    """A tab per variant with its ``V/summary`` document."""
    return rrb.Tabs(
        *[rrb.TextDocumentView(origin=f"/{variant}/summary", name=variant) for variant in variants],
        name="final metrics",
    )


def variants_blueprint(
    variants: Sequence[str],
    scenes: Sequence[rrb.Spatial2DView],
    panes: Sequence[rrb.Container | rrb.View],
    pane_shares: Sequence[float],
    *,
    name: str | None = None,
    time_panel: str | None = None,
) -> rrb.Blueprint:
    """The default blueprint: ``scenes`` in a row (3/5 of the height), below them ``panes`` and the
    ``summary_tabs`` of ``variants``.

    Everything sits in one top-level ``Vertical`` (several top-level containers would become tabs).

    Args:
        panes, pane_shares: the time-series panes and their widths relative to the summaries' 1.
        name: the lower row's name, if any.
        time_panel: the time panel's state (e.g. ``"collapsed"``), or ``None`` for the viewer's default.
    """
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*scenes, name="scenes"),
            rrb.Horizontal(*panes, summary_tabs(variants), column_shares=[*pane_shares, 1], name=name),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time", state=time_panel),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
