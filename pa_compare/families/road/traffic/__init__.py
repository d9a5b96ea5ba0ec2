"""Human-model traffic scenes from SUMO (the optional extra ``traffic``: ``pip install -e '.[traffic]'``).

- ``networks``: SUMO networks (plain-XML nodes, edges, connections -> ``netconvert``) for an unsignalised
  intersection, a T-junction and a lane merge laid out like the road family's geometry
  (``pa_compare.families.road.scenario``: right-hand traffic, lanes 3.5 m wide).
- ``demand``: seeded random demand (explicit vehicles: departure times, routes, driver types).
- ``record``: runs SUMO in-process (``libsumo``) at 0.1 s steps and records every vehicle's state and lane.
- ``export``: one CommonRoad 2020a XML scene per recording (lanelets from SUMO's lanes, one vehicle as the
  ego's planning problem, the others as dynamic obstacles) and the ego's human trajectory beside it.

SUMO (``eclipse-sumo``, ``libsumo``, ``sumolib``) and commonroad-io are imported inside functions only, so
this package imports without them; using it without SUMO raises ``MissingTrafficExtra`` (an ImportError)
naming the install line. See docs/design.md, "Human-model traffic (SUMO)".
"""

from __future__ import annotations

import contextlib
import io

INSTALL_HINT = "install the traffic extra: pip install -e '.[traffic]'"
TRAFFIC_SCENARIOS: tuple[str, ...] = ("intersection", "t-junction", "lane-merge")


class MissingTrafficExtra(ImportError):
    """SUMO is not installed; the message says which extra to install."""


def require_sumo():
    """``(sumo, libsumo)``: SUMO's binaries package and its in-process API, or ``MissingTrafficExtra``."""
    try:
        # libsumo prints a warning about pyarrow (used only for Parquet output, not here) on import: not ours.
        with contextlib.redirect_stdout(io.StringIO()):
            import libsumo
        import sumo
    except ImportError as error:
        raise MissingTrafficExtra(f"human-model traffic needs SUMO ({error}); {INSTALL_HINT}") from error
    return sumo, libsumo
