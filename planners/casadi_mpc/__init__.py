"""The gradient MPC (CasADi + IPOPT) with the closed-form Gaussian KL; registered as ``casadi_mpc``."""

from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import PlannerEntry

CASADI_MPC = PlannerEntry(
    factories={
        ProblemKind.UNICYCLE_SINGLE: "planners.casadi_mpc.planner:make_casadi_mpc",
        ProblemKind.UNICYCLE_GAME: "planners.casadi_mpc.planner:make_casadi_mpc",
        ProblemKind.BICYCLE_ROAD: "planners.casadi_mpc.road:make_road_casadi_mpc",
    },
    description="gradient MPC (CasADi: IPOPT; fatrop on roads), closed-form KL",
)
