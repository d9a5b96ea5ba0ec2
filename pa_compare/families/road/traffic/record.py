"""Recording SUMO traffic: every vehicle's state and lane at every 0.1 s step, read in-process with libsumo.

One scene is one SUMO run: network ``name`` (``networks``), a seeded demand (``demand``) and SUMO's own
random numbers from ``--seed``, all derived from ``(seed, scene)``, so a scene is a function of them. The
run lasts ``duration_s``; after each ``simulationStep`` every vehicle in the network is read:

- ``front_xy``: SUMO's position, the middle of the front bumper (``vehicle.getPosition``), as SUMO
  itself reports it (its fcd output, for instance);
- ``xy``: the middle of the car (``front_xy`` less half its length along the heading), what CommonRoad
  states mean;
- ``yaw``: the heading (rad, counter-clockwise from +x, in (-pi, pi]) from SUMO's angle (degrees,
  clockwise from north); ``speed`` (m/s); ``lane`` (SUMO lane id, ``:C_3_0`` for a lane inside a
  junction) and ``lane_pos`` (m along it).

Step ``k`` is SUMO's time ``k * dt_s``, ``k = 0 .. duration_s / dt_s - 1``: the states SUMO computes in the
step that starts then (the time SUMO's fcd output gives them, the time a vehicle departs). Teleports are off (``--time-to-teleport -1``), so every
vehicle's track is contiguous from its insertion to its arrival; collisions are only reported
(``--collision.action warn``) and listed in ``Recording.collisions``.
"""

from __future__ import annotations

import math
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pa_compare.families.road.traffic import TRAFFIC_SCENARIOS, require_sumo
from pa_compare.families.road.traffic.demand import (
    VEHICLE_LENGTH_M,
    YIELDING_ORIGINS,
    Departure,
    draw_demand,
    route_file,
)
from pa_compare.families.road.traffic.networks import build_network, sumo_binary

DT_S = 0.1
LANE_CHANGE_DURATION_S = 3.0
DEFAULT_DURATION_S = 60.0


@dataclass(frozen=True)
class SumoLane:
    lane_id: str
    shape: np.ndarray  # (P, 2) centre line (m)
    width_m: float
    successors: tuple[str, ...]


@dataclass(frozen=True)
class Track:
    """One vehicle's recording: states at steps ``first_step .. first_step + len - 1``."""

    vehicle_id: str
    departure: Departure
    first_step: int
    front_xy: np.ndarray  # (T, 2)
    xy: np.ndarray  # (T, 2)
    yaw: np.ndarray  # (T,)
    speed: np.ndarray  # (T,)
    lane: tuple[str, ...]
    lane_pos: np.ndarray  # (T,)
    arrived: bool  # left the network at the end of its route before the run ended

    @property
    def steps(self) -> np.ndarray:
        return self.first_step + np.arange(len(self.speed))

    @property
    def last_step(self) -> int:
        return self.first_step + len(self.speed) - 1


@dataclass(frozen=True)
class Recording:
    scenario: str
    seed: int
    scene: int
    sumo_seed: int
    dt_s: float
    num_steps: int
    tracks: tuple[Track, ...]
    lanes: dict[str, SumoLane]
    ego: str  # the vehicle id chosen as the ego
    collisions: tuple[tuple[int, str, str], ...] = field(default=())  # (step, collider, victim)

    def track(self, vehicle_id: str) -> Track:
        for track in self.tracks:
            if track.vehicle_id == vehicle_id:
                return track
        raise KeyError(f"no vehicle {vehicle_id!r} in the recording")


def scene_seeds(seed: int, scene: int) -> tuple[np.random.Generator, np.random.Generator, int]:
    """The demand generator, the ego-choice generator and SUMO's ``--seed`` of scene ``scene``."""
    sequence = np.random.SeedSequence([int(seed), int(scene), 0x7AFF1C])
    demand, ego, sumo = sequence.spawn(3)
    return np.random.default_rng(demand), np.random.default_rng(ego), int(sumo.generate_state(1)[0] % 2**31)


def sumo_arguments(net: Path, routes: Path, duration_s: float, sumo_seed: int) -> list[str]:
    """SUMO's command line for one scene (the first entry is the binary; libsumo ignores it)."""
    return [
        sumo_binary("sumo"),
        "--net-file", str(net),
        "--route-files", str(routes),
        "--begin", "0",
        "--end", repr(float(duration_s)),
        "--step-length", repr(DT_S),
        "--seed", str(sumo_seed),
        "--lanechange.duration", repr(LANE_CHANGE_DURATION_S),
        "--time-to-teleport", "-1",
        "--collision.action", "warn",
        "--collision.check-junctions", "true",
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--duration-log.disable", "true",
    ]  # fmt: skip


def prepare_scene(
    name: str, seed: int, scene: int, folder: Path, duration_s: float, rates_vph: dict[str, float] | None = None
) -> tuple[list[str], list[Departure], np.random.Generator, int]:
    """Write scene ``scene``'s network and routes into ``folder``: ``(SUMO arguments, departures, ego rng, seed)``."""
    if name not in TRAFFIC_SCENARIOS:
        raise KeyError(f"unknown traffic scenario {name!r}; valid: {', '.join(TRAFFIC_SCENARIOS)}")
    demand_rng, ego_rng, sumo_seed = scene_seeds(seed, scene)
    net = build_network(name, folder)
    departures = draw_demand(name, demand_rng, duration_s, rates_vph)
    routes = folder / f"{name}.rou.xml"
    routes.write_text(route_file(departures))
    return sumo_arguments(net, routes, duration_s, sumo_seed), departures, ego_rng, sumo_seed


def record_scene(
    name: str,
    seed: int,
    scene: int = 0,
    duration_s: float = DEFAULT_DURATION_S,
    rates_vph: dict[str, float] | None = None,
    fcd_output: str | os.PathLike | None = None,
) -> Recording:
    """Run and record scene ``scene`` of traffic scenario ``name`` (``fcd_output``: also let SUMO write its
    own trajectories there, at 9 decimals, to check the recording against)."""
    _, libsumo = require_sumo()
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s: must be a finite number > 0, got {duration_s}")
    with tempfile.TemporaryDirectory(prefix="pa-traffic-") as folder:
        folder = Path(folder)
        arguments, departures, ego_rng, sumo_seed = prepare_scene(name, seed, scene, folder, duration_s, rates_vph)
        if fcd_output is not None:
            arguments += ["--fcd-output", str(fcd_output), "--precision", "9"]
        lanes = read_lanes(folder / f"{name}.net.xml")
        num_steps = int(round(duration_s / DT_S))
        rows: dict[str, list[tuple]] = {}
        first: dict[str, int] = {}
        collisions = []
        libsumo.start(arguments)
        try:
            for step in range(num_steps):
                # SUMO's time of a step is the time at its start (that of its fcd output, of a departure)
                assert round(libsumo.simulation.getTime() / DT_S) == step
                libsumo.simulationStep()
                for vehicle_id in libsumo.vehicle.getIDList():
                    x, y = libsumo.vehicle.getPosition(vehicle_id)
                    rows.setdefault(vehicle_id, []).append(
                        (
                            x,
                            y,
                            libsumo.vehicle.getAngle(vehicle_id),
                            libsumo.vehicle.getSpeed(vehicle_id),
                            libsumo.vehicle.getLaneID(vehicle_id),
                            libsumo.vehicle.getLanePosition(vehicle_id),
                        )
                    )
                    first.setdefault(vehicle_id, step)
                for collision in libsumo.simulation.getCollisions():
                    collisions.append((step, collision.collider, collision.victim))
            present = set(libsumo.vehicle.getIDList())
        finally:
            libsumo.close()
    by_id = {departure.vehicle_id: departure for departure in departures}
    tracks = tuple(
        _track(vehicle_id, by_id[vehicle_id], first[vehicle_id], rows[vehicle_id], vehicle_id not in present)
        for vehicle_id in sorted(rows, key=lambda v: (first[v], v))
    )
    if not tracks:
        raise ValueError(
            f"{name} scene {scene} (seed {seed}): no vehicle entered the network in {duration_s} s; "
            "simulate longer or raise the demand"
        )
    ego = choose_ego(name, tracks, ego_rng)
    return Recording(name, int(seed), int(scene), sumo_seed, DT_S, num_steps, tracks, lanes, ego, tuple(collisions))


def sumo_yaw(angle_deg: np.ndarray) -> np.ndarray:
    """SUMO's angle (degrees clockwise from north) as a heading in (-pi, pi] counter-clockwise from +x."""
    yaw = np.radians(90.0 - np.asarray(angle_deg, dtype=float))
    return np.pi - np.mod(np.pi - yaw, 2 * np.pi)


def _track(vehicle_id: str, departure: Departure, first_step: int, rows: list[tuple], arrived: bool) -> Track:
    front = np.array([(row[0], row[1]) for row in rows])
    yaw = sumo_yaw([row[2] for row in rows])
    heading = np.stack((np.cos(yaw), np.sin(yaw)), axis=1)
    return Track(
        vehicle_id,
        departure,
        first_step,
        front,
        front - 0.5 * VEHICLE_LENGTH_M * heading,
        yaw,
        np.array([row[3] for row in rows]),
        tuple(row[4] for row in rows),
        np.array([row[5] for row in rows]),
        arrived,
    )


def choose_ego(name: str, tracks: tuple[Track, ...], rng: np.random.Generator) -> str:
    """The ego: drawn from the vehicles that drove their whole route during the run and came from a yielding
    origin (minor road, ending lane); failing that from those that drove their whole route, then from all."""
    complete = [track for track in tracks if track.arrived and track.first_step > 0 and len(track.speed) > 1]
    yielding = [track for track in complete if track.departure.origin in YIELDING_ORIGINS[name]]
    longest = [track for track in tracks if len(track.speed) > 1] or list(tracks)
    pool = yielding or complete or longest
    return pool[int(rng.integers(len(pool)))].vehicle_id


def read_lanes(net_file: Path) -> dict[str, SumoLane]:
    """Every lane of a SUMO network (junction-internal ones included) with its successors: a connection with
    ``via`` leads into that internal lane, one without into its ``to`` lane."""
    root = ET.parse(net_file).getroot()
    lanes = {}
    for edge in root.iter("edge"):
        for lane in edge.iter("lane"):
            shape = np.array([[float(v) for v in point.split(",")[:2]] for point in lane.get("shape").split()])
            lanes[lane.get("id")] = (shape, float(lane.get("width", "3.2")))
    successors: dict[str, list[str]] = {lane_id: [] for lane_id in lanes}
    for connection in root.iter("connection"):
        source = f"{connection.get('from')}_{connection.get('fromLane')}"
        target = connection.get("via") or f"{connection.get('to')}_{connection.get('toLane')}"
        if source in successors and target in lanes and target not in successors[source]:
            successors[source].append(target)
    return {
        lane_id: SumoLane(lane_id, shape, width, tuple(sorted(successors[lane_id])))
        for lane_id, (shape, width) in sorted(lanes.items())
    }
