"""SUMO networks laid out like the road family's geometry, written as plain XML and built with ``netconvert``.

Right-hand traffic, every lane ``LANE_WIDTH_M`` = 3.5 m wide (``pa_compare.families.road.scenario``), metres
in the same world frame (x east, y north), speed limit ``SPEED_LIMIT_MPS`` on every edge:

- ``t-junction``: the road family's T-junction. A two-way main road along x in [-120, 120] m (eastbound lane
  centre y = -1.75, westbound y = +1.75) and a two-way minor road from the south, x = 0 its centre line
  (northbound lane centre x = +1.75, as in ``t_junction_network``) from y = -60 m. The junction is
  unsignalised, of SUMO type ``priority``: the main road has right of way, the minor road yields.
- ``intersection``: the T-junction with the minor road continued north to y = +60 m: an unsignalised
  four-arm crossing, main road priority.
- ``lane-merge``: the road family's lane merge. A main lane along y = 0 from x = -80 m and a lane on its
  left (centre y = 3.5) that ends at x = 30 m (where ``lane_merge_network``'s taper ends); the main lane
  continues to x = 150 m. Both lanes lead into it through a SUMO ``zipper`` junction (its lanes inside
  the junction are the taper: the left lane's successor is the main lane, as lane 5 -> lane 3 in
  ``lane_merge_network``), so a left-lane driver either changes lanes before the end (LC2013) or merges
  at the zipper, taking turns with the main lane's vehicles by gap acceptance.

Edges' ids name their ends (``W2C``: from the west end to the centre); every edge has one lane (``_0``)
but the merge's approach ``A2M``, whose lane 1 is the ending left lane. ``ROUTES`` lists each network's
routes: every origin to every other exit, no U-turns.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from pa_compare.families.road.traffic import TRAFFIC_SCENARIOS, require_sumo

LANE_WIDTH_M = 3.5
SPEED_LIMIT_MPS = 13.89  # 50 km/h
MAIN_PRIORITY, MINOR_PRIORITY = 2, 1


@dataclass(frozen=True)
class Edge:
    edge_id: str
    start: str  # node ids
    end: str
    priority: int
    lanes: int = 1
    shape: tuple[tuple[float, float], ...] | None = None  # the lanes' centre (spreadType center)


@dataclass(frozen=True)
class NetworkSpec:
    """One network: its nodes (id -> (x, y, SUMO junction type)), edges, explicit lane connections
    ``(from edge, from lane, to edge, to lane)`` (edges without them get netconvert's), and routes."""

    name: str
    nodes: dict[str, tuple[float, float, str]]
    edges: tuple[Edge, ...]
    connections: tuple[tuple[str, int, str, int], ...]
    routes: dict[str, tuple[str, ...]]


def _crossing(arms: tuple[str, ...], main: tuple[str, ...]) -> NetworkSpec:
    ends = {"W": (-120.0, 0.0), "E": (120.0, 0.0), "S": (0.0, -60.0), "N": (0.0, 60.0)}
    nodes = {"C": (0.0, 0.0, "priority")} | {arm: (*ends[arm], "dead_end") for arm in arms}
    edges = []
    for arm in arms:
        priority = MAIN_PRIORITY if arm in main else MINOR_PRIORITY
        edges += [Edge(f"{arm}2C", arm, "C", priority), Edge(f"C2{arm}", "C", arm, priority)]
    routes = {
        f"{origin}{destination}": (f"{origin}2C", f"C2{destination}")
        for origin in arms
        for destination in arms
        if origin != destination
    }
    name = "intersection" if len(arms) == 4 else "t-junction"
    return NetworkSpec(name, nodes, tuple(edges), (), routes)


def _lane_merge() -> NetworkSpec:
    w = LANE_WIDTH_M
    nodes = {"A": (-80.0, 0.0, "dead_end"), "M": (30.0, 0.0, "zipper"), "B": (150.0, 0.0, "dead_end")}
    edges = (
        Edge("A2M", "A", "M", MAIN_PRIORITY, lanes=2, shape=((-80.0, w / 2), (30.0, w / 2))),
        Edge("M2B", "M", "B", MAIN_PRIORITY, shape=((30.0, 0.0), (150.0, 0.0))),
    )
    return NetworkSpec("lane-merge", nodes, edges, (("A2M", 0, "M2B", 0), ("A2M", 1, "M2B", 0)), {"AB": ("A2M", "M2B")})


def network_spec(name: str) -> NetworkSpec:
    """The network of traffic scenario ``name``; an unknown name raises ``KeyError`` listing the valid ones."""
    if name == "intersection":
        return _crossing(("W", "E", "S", "N"), main=("W", "E"))
    if name == "t-junction":
        return _crossing(("W", "E", "S"), main=("W", "E"))
    if name == "lane-merge":
        return _lane_merge()
    raise KeyError(f"unknown traffic scenario {name!r}; valid: {', '.join(TRAFFIC_SCENARIOS)}")


def _plain_xml(spec: NetworkSpec) -> dict[str, str]:
    nodes = "".join(
        f'  <node id="{node}" x="{x!r}" y="{y!r}" type="{kind}"/>\n' for node, (x, y, kind) in spec.nodes.items()
    )
    edges = ""
    for edge in spec.edges:
        shape = ""
        if edge.shape is not None:
            shape = ' spreadType="center" shape=' + quoteattr(" ".join(f"{x!r},{y!r}" for x, y in edge.shape))
        edges += (
            f'  <edge id="{edge.edge_id}" from="{edge.start}" to="{edge.end}" priority="{edge.priority}" '
            f'numLanes="{edge.lanes}" speed="{SPEED_LIMIT_MPS}" width="{LANE_WIDTH_M}"{shape}/>\n'
        )
    connections = "".join(
        f'  <connection from="{a}" fromLane="{i}" to="{b}" toLane="{j}"/>\n' for a, i, b, j in spec.connections
    )
    return {
        "nod": f"<nodes>\n{nodes}</nodes>\n",
        "edg": f"<edges>\n{edges}</edges>\n",
        "con": f"<connections>\n{connections}</connections>\n",
    }


def sumo_binary(name: str) -> str:
    """The path of SUMO's program ``name`` (``netconvert``, ``sumo``) from the ``eclipse-sumo`` package."""
    sumo, _ = require_sumo()
    path = Path(sumo.SUMO_HOME) / "bin" / name
    return str(path) if path.exists() else name


def build_network(name: str, folder: str | os.PathLike) -> Path:
    """Write network ``name``'s plain XML into ``folder`` and convert it; returns ``folder/NAME.net.xml``."""
    spec = network_spec(name)
    folder = Path(folder)
    files = {}
    for suffix, text in _plain_xml(spec).items():
        files[suffix] = folder / f"{name}.{suffix}.xml"
        files[suffix].write_text(text)
    net = folder / f"{name}.net.xml"
    command = [
        sumo_binary("netconvert"),
        "--node-files", str(files["nod"]),
        "--edge-files", str(files["edg"]),
        "--connection-files", str(files["con"]),
        "--no-turnarounds", "true",
        "--offset.disable-normalization", "true",  # keep our world coordinates
        "--output-file", str(net),
        "--no-warnings", "true",
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"netconvert failed for {name!r}: {result.stderr.strip() or result.stdout.strip()}")
    return net
