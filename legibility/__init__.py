"""The legibility baseline after McPherson & Sastry (IROS 2021): observer, objective, planner.

Registered as ``legibility`` (MPPI) and ``legibility_mpc`` (gradient MPC); both ignore lambda, so a
lambda sweep runs them once.
"""

from pa_compare.planning.interface import ProblemKind
from pa_compare.planning.registry import PlannerEntry

LEGIBILITY = PlannerEntry(
    factories={ProblemKind.UNICYCLE_SINGLE: "legibility.planner:make_legible_mppi"},
    uses_predictability_weight=False,
    description="legibility baseline on MPPI (observer log-odds of the true goal)",
)
LEGIBILITY_MPC = PlannerEntry(
    factories={ProblemKind.UNICYCLE_SINGLE: "legibility.planner:make_legible_casadi_mpc"},
    uses_predictability_weight=False,
    description="legibility baseline on the gradient MPC",
)
