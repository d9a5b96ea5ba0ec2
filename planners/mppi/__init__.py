"""MPPI, the paper's sampling planner: the unicycle planner and kernel, the road planner and kernel.

Registered as ``mppi`` for every problem kind (``MPPI``, entry-point group ``pa_compare.planners``).
"""

from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import PlannerEntry

MPPI = PlannerEntry(
    factories={
        ProblemKind.UNICYCLE_SINGLE: "planners.mppi.planner:make_mppi",
        ProblemKind.UNICYCLE_GAME: "planners.mppi.planner:make_mppi",
        ProblemKind.BICYCLE_ROAD: "planners.mppi.road_planner:make_road_mppi",
    },
    description="MPPI with the predictability term (the paper's planner)",
)
