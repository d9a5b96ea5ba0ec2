"""Seeded random demand: explicit vehicles (departure time, route, lane, driver type) as a SUMO route file.

Arrivals on every origin (an approach, or a lane of the merge's approach) are a Poisson process of
``rate_vph`` vehicles per hour over ``[0, duration_s)``; each vehicle's destination is drawn uniformly
from its origin's routes and its driver type from ``DRIVER_MIX``. Everything random here comes from one
numpy generator seeded with the scene's seed, so the file is a function of the seed; what is random
inside SUMO (speed factors, the drivers' imperfection ``sigma``) comes from SUMO's own ``--seed``
(``pa_compare.families.road.traffic.record``).

Driver models (SUMO vType attributes, all with ``carFollowModel="Krauss"`` and ``laneChangeModel="LC2013"``,
a 4.5 m x 1.8 m car as the road family's ``BicycleParameters``):

- car following: Krauss with driver imperfection ``sigma`` (random deceleration), reaction time ``tau``,
  each driver's desired speed ``speedFactor`` x the limit, drawn per vehicle from a normal distribution.
- lane changing: LC2013 (strategic, cooperative, speed gain and keep-right motivations; ``lcAssertive``
  scales the gaps a driver accepts), with lane changes lasting ``--lanechange.duration`` seconds.
- junctions: gap acceptance ``jmTimegapMinor`` (the time gap a driver on a minor road accepts to a
  priority vehicle), ``impatience`` (willingness to force priority vehicles to brake, growing with the
  waiting time), ``jmIgnoreFoeProb`` 0 (no driver ignores a foe outright: collisions would be by
  construction, not by behaviour).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pa_compare.families.road.traffic.networks import network_spec

#: Driver types: (share, vType attributes). Shares sum to 1.
DRIVER_TYPES: dict[str, tuple[float, dict[str, str]]] = {
    "cautious": (
        0.3,
        {
            "accel": "2.0", "decel": "4.0", "sigma": "0.3", "tau": "1.4", "speedFactor": "normc(0.9,0.08,0.7,1.1)",
            "jmTimegapMinor": "1.8", "impatience": "0.0", "lcAssertive": "0.8", "lcCooperative": "1.0",
        },
    ),
    "normal": (
        0.5,
        {
            "accel": "2.6", "decel": "4.5", "sigma": "0.5", "tau": "1.0", "speedFactor": "normc(1.0,0.1,0.8,1.2)",
            "jmTimegapMinor": "1.0", "impatience": "0.3", "lcAssertive": "1.0", "lcCooperative": "0.8",
        },
    ),
    "assertive": (
        0.2,
        {
            "accel": "3.0", "decel": "5.0", "sigma": "0.7", "tau": "0.8", "speedFactor": "normc(1.1,0.1,0.9,1.3)",
            "jmTimegapMinor": "0.6", "impatience": "0.8", "lcAssertive": "2.0", "lcCooperative": "0.5",
        },
    ),
}  # fmt: skip
COMMON_TYPE = {
    "carFollowModel": "Krauss",
    "laneChangeModel": "LC2013",
    "length": "4.5",
    "width": "1.8",
    "minGap": "2.5",
    "emergencyDecel": "9.0",
    "jmIgnoreFoeProb": "0",
}
VEHICLE_LENGTH_M, VEHICLE_WIDTH_M = 4.5, 1.8

#: Default arrival rates (vehicles per hour) per origin of each network.
DEFAULT_RATES_VPH: dict[str, dict[str, float]] = {
    "intersection": {"W": 500.0, "E": 500.0, "S": 250.0, "N": 250.0},
    "t-junction": {"W": 500.0, "E": 500.0, "S": 300.0},
    "lane-merge": {"lane0": 700.0, "lane1": 400.0},
}
#: Origins that yield (minor road, the ending lane): the ego is drawn from their vehicles first.
YIELDING_ORIGINS = {"intersection": ("S", "N"), "t-junction": ("S",), "lane-merge": ("lane1",)}


@dataclass(frozen=True)
class Departure:
    vehicle_id: str
    time_s: float
    origin: str
    route: tuple[str, ...]  # edge ids
    lane: int
    driver: str


def draw_demand(
    name: str, rng: np.random.Generator, duration_s: float, rates_vph: dict[str, float] | None = None
) -> list[Departure]:
    """The vehicles of one scene of network ``name``, in departure order (ids ``veh000``, ``veh001``...)."""
    spec = network_spec(name)
    rates = dict(DEFAULT_RATES_VPH[name] if rates_vph is None else rates_vph)
    unknown = sorted(set(rates) - set(DEFAULT_RATES_VPH[name]))
    if unknown:
        raise KeyError(f"{name}: unknown origin(s) {unknown}; valid: {sorted(DEFAULT_RATES_VPH[name])}")
    drivers = list(DRIVER_TYPES)
    shares = np.array([DRIVER_TYPES[d][0] for d in drivers])
    drawn = []
    for origin in sorted(rates):  # a fixed order: the draws depend on nothing but the seed
        rate = rates[origin]
        if rate <= 0:
            continue
        if name == "lane-merge":
            routes, lane = [spec.routes["AB"]], int(origin.removeprefix("lane"))
        else:
            routes, lane = [route for key, route in sorted(spec.routes.items()) if key[0] == origin], 0
        time = float(rng.exponential(3600.0 / rate))
        while time < duration_s:
            route = routes[int(rng.integers(len(routes)))]
            driver = drivers[int(rng.choice(len(drivers), p=shares))]
            drawn.append((round(time, 1), origin, route, lane, driver))
            time += float(rng.exponential(3600.0 / rate))
    drawn.sort(key=lambda item: (item[0], item[1]))
    return [Departure(f"veh{index:03d}", *item) for index, item in enumerate(drawn)]


def route_file(departures: list[Departure]) -> str:
    """The SUMO route file of ``departures``: the driver vTypes and one ``<vehicle>`` each."""
    lines = ["<routes>"]
    for driver, (_, attributes) in DRIVER_TYPES.items():
        merged = COMMON_TYPE | attributes
        lines.append(f'  <vType id="{driver}" ' + " ".join(f'{key}="{value}"' for key, value in merged.items()) + "/>")
    for departure in departures:
        lines.append(
            f'  <vehicle id="{departure.vehicle_id}" type="{departure.driver}" depart="{departure.time_s:.1f}" '
            f'departLane="{departure.lane}" departSpeed="max" departPos="base">'
        )
        lines.append(f'    <route edges="{" ".join(departure.route)}"/>')
        lines.append("  </vehicle>")
    lines.append("</routes>")
    return "\n".join(lines) + "\n"
