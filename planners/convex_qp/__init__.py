"""The convex QP baseline (cvxpy + OSQP), in which the Gaussian KL is exactly quadratic; ``convex_qp``."""

from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import PlannerEntry

CONVEX_QP = PlannerEntry(
    factories={
        ProblemKind.UNICYCLE_SINGLE: "planners.convex_qp.planner:make_convex_qp",
        ProblemKind.UNICYCLE_GAME: "planners.convex_qp.planner:make_convex_qp",
        ProblemKind.BICYCLE_ROAD: "planners.convex_qp.road:make_road_convex_qp",
    },
    description="convex QP (OSQP) on the linearised model; sequential convex programming on roads",
)
