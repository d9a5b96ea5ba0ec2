"""The game's joint NLP in stage-wise (optimal-control) form, solved by fatrop's structured interior point.

``pa_compare.prediction.game`` states the game and its reference formulation (IPOPT + MUMPS on the
agent-major variable vector). This module builds the *same* NLP as an OCP over the joint state, so
that fatrop (shipped with CasADi) can factor its KKT system stage by stage with a Riccati recursion
instead of a general sparse LDL^T.

Stages ``k = 0..H``. Stage ``k < H`` has the state ``X_k`` (every agent's ``x, y, theta``; none at
``k = 0``, where the observed joint state is a parameter) plus, for ``1 <= k <= H - 1``, the previous
joint control ``W_k``, and the controls ``U_k`` (every agent's ``v, omega``) and the separation slacks
``s_k+1`` of every pair. The last stage has only ``X_H``. Gap-closing constraints
``X_k+1 - F(X_k, U_k) = 0`` and ``W_k+1 - U_k = 0``; the path constraints of stage ``k`` are the
separations at step ``k + 1``. Three rewritings make every cost and constraint term depend on one
stage only (fatrop needs a block-diagonal Lagrangian Hessian and stage-local path constraints):

- the smoothness term ``(u_k - u_k-1) / dt`` uses ``W_k`` for ``u_k-1``;
- the rotation reward over step ``k -> k + 1`` and the separation at step ``k + 1`` use
  ``p_k+1 = F_p(X_k, U_k)`` (the forward-Euler position) instead of the next stage's state.

Every rewriting is exact wherever the dynamics hold, so both NLPs have the same feasible set, the
same objective on it and the same local solutions (equilibria). The multipliers of the bounds and of
the separation rows carry over unchanged; the dynamics multipliers of the reference formulation
differ by the derivatives of the rewritten terms and are recovered exactly from its state rows of
stationarity (a backward recursion, ``recover_dynamics_multipliers``), so a solution is returned in
the reference layout with multipliers that satisfy the reference KKT conditions.

fatrop takes no dual start (CasADi 3.8's interface passes only the primal guess to fatrop), so a
warm solve starts from the shifted primal solution alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from pa_compare.core.dynamics import ControlBounds
from pa_compare.prediction import game


@dataclass(frozen=True)
class StagewiseLayout:
    """Index maps between the stage-wise vectors and the reference (``VariableLayout``) vectors.

    Attributes:
        reference_of_stagewise: for every reference variable, its index in the stage-wise vector.
        previous_controls: ``(H - 1, 2N)`` stage-wise indices of ``W_1..W_H-1``.
        separation_rows: for every reference separation row (pair-major, step-minor), its stage-wise row.
        num_variables, num_constraints: sizes of the stage-wise vectors.
        nx, nu, ng: the OCP dimensions per stage (fatrop's manual structure).
    """

    reference_of_stagewise: np.ndarray
    previous_controls: np.ndarray
    separation_rows: np.ndarray
    num_variables: int
    num_constraints: int
    nx: tuple[int, ...]
    nu: tuple[int, ...]
    ng: tuple[int, ...]


def stagewise_layout(layout) -> StagewiseLayout:
    """The stage-wise ordering of ``layout`` (a ``pa_compare.prediction.game.VariableLayout``)."""
    num_agents, horizon, num_pairs = layout.num_agents, layout.horizon_steps, len(layout.pairs)
    reference = np.full(layout.num_variables, -1, dtype=int)
    previous = np.empty((max(horizon - 1, 0), 2 * num_agents), dtype=int)
    nx, nu, ng = [], [], []
    position = 0
    for k in range(horizon + 1):
        # state X_k (k >= 1): agent-major x, y, theta
        if k >= 1:
            for agent in range(num_agents):
                start = layout.agent_slice(agent).start + 3 * (k - 1)
                reference[start : start + 3] = np.arange(position, position + 3)
                position += 3
        if 1 <= k <= horizon - 1:
            previous[k - 1] = np.arange(position, position + 2 * num_agents)
            position += 2 * num_agents
        nx.append((3 * num_agents if k >= 1 else 0) + (2 * num_agents if 1 <= k <= horizon - 1 else 0))
        if k < horizon:
            for agent in range(num_agents):
                start = layout.agent_slice(agent).start + 3 * horizon + 2 * k
                reference[start : start + 2] = np.arange(position, position + 2)
                position += 2
            for pair in range(num_pairs):
                reference[layout.pair_slack_slice(pair).start + k] = position
                position += 1
            nu.append(2 * num_agents + num_pairs)
            ng.append(num_pairs)
        else:
            nu.append(0)
            ng.append(0)
    assert np.all(reference >= 0) and position == layout.num_variables + previous.size
    separation_rows = np.empty(num_pairs * horizon, dtype=int)
    row = 0
    for k in range(horizon):
        row += nx[k + 1]  # the gap-closing rows into stage k + 1
        for pair in range(num_pairs):
            separation_rows[pair * horizon + k] = row  # separation at step k + 1
            row += 1
    return StagewiseLayout(reference, previous, separation_rows, position, row, tuple(nx), tuple(nu), tuple(ng))


@dataclass(frozen=True)
class StagewiseProblem:
    """The stage-wise NLP and what maps its results back to the reference layout."""

    problem: dict
    layout: StagewiseLayout
    lower_x: np.ndarray
    upper_x: np.ndarray
    lower_g: np.ndarray
    upper_g: np.ndarray
    recover: ca.Function  # (reference primal, parameters, separation multipliers) -> dynamics multipliers


def build_stagewise_problem(config, layout, dt_s: float, bounds: ControlBounds, reference_problem: dict):
    """The stage-wise NLP of the game (``config``, ``layout``) and the multiplier map.

    ``reference_problem`` is the reference formulation's ``{"x", "p", "f", "g"}`` (used only to
    recover the reference dynamics multipliers).
    """
    stages = stagewise_layout(layout)
    num_agents, horizon, pairs = layout.num_agents, layout.horizon_steps, layout.pairs
    w = ca.SX.sym("w", stages.num_variables)
    parameters = ca.SX.sym("p", 5 * num_agents)
    initial = ca.reshape(parameters[: 3 * num_agents], 3, num_agents).T
    goals = ca.reshape(parameters[3 * num_agents :], 2, num_agents).T
    z = w[stages.reference_of_stagewise.tolist()]  # the reference variables, in reference order

    def state(agent, k):
        if k == 0:
            return initial[agent, :].T
        start = layout.agent_slice(agent).start + 3 * (k - 1)
        return z[start : start + 3]

    def control(agent, k):
        start = layout.agent_slice(agent).start + 3 * horizon + 2 * k
        return z[start : start + 2]

    def previous_control(agent, k):  # W_k, 1 <= k <= H - 1
        return w[stages.previous_controls[k - 1, 2 * agent : 2 * agent + 2].tolist()]

    def slack(pair, k):  # s at step k (1..H)
        return z[layout.pair_slack_slice(pair).start + k - 1]

    objective = 0
    rows = []
    for k in range(horizon):
        nxt = [game.unicycle_step_symbolic(state(a, k), control(a, k), dt_s) for a in range(num_agents)]
        # gap-closing rows into stage k + 1
        for agent in range(num_agents):
            rows.append(state(agent, k + 1) - nxt[agent])
        if k + 1 <= horizon - 1:
            for agent in range(num_agents):
                rows.append(previous_control(agent, k + 1) - control(agent, k))
        # stage k's path constraints: the separations at step k + 1, on the forward-Euler positions
        for index, (i, j) in enumerate(pairs):
            gap = nxt[i][:2] - nxt[j][:2]
            rows.append(ca.dot(gap, gap) + slack(index, k + 1))
        # stage k's cost
        for agent in range(num_agents):
            if k >= 1:
                objective += game.goal_term(config, state(agent, k)[:2], goals[agent, :].T)
                objective += game.smoothness_term(config, control(agent, k), previous_control(agent, k), dt_s)
            objective += game.effort_term(config, control(agent, k))
        for index, (i, j) in enumerate(pairs):
            objective += config.slack_penalty * slack(index, k + 1)
            if config.rotation_reward > 0:
                before = state(j, k)[:2] - state(i, k)[:2]
                after = nxt[j][:2] - nxt[i][:2]
                objective -= game.rotation_term(config, before, after)
    for agent in range(num_agents):  # the last stage: the goal term at step H
        objective += game.goal_term(config, state(agent, horizon)[:2], goals[agent, :].T)
    g = ca.vertcat(*rows)
    assert g.numel() == stages.num_constraints

    lower_x = np.full(stages.num_variables, -np.inf)
    upper_x = np.full(stages.num_variables, np.inf)
    for agent in range(num_agents):
        for k in range(horizon):
            index = stages.reference_of_stagewise[layout.agent_slice(agent).start + 3 * horizon + 2 * k]
            lower_x[index : index + 2] = bounds.low
            upper_x[index : index + 2] = bounds.high
    lower_x[stages.reference_of_stagewise[layout.slack_slice]] = 0.0
    lower_g = np.zeros(stages.num_constraints)
    upper_g = np.zeros(stages.num_constraints)
    lower_g[stages.separation_rows] = config.separation_m**2
    upper_g[stages.separation_rows] = np.inf
    recover = recover_dynamics_multipliers(layout, dt_s, reference_problem)
    return StagewiseProblem(
        {"x": w, "p": parameters, "f": objective, "g": g}, stages, lower_x, upper_x, lower_g, upper_g, recover
    )


def recover_dynamics_multipliers(layout, dt_s: float, reference_problem: dict) -> ca.Function:
    """``(z, p, mu) -> lambda_dyn``: the reference dynamics multipliers from its state rows of stationarity.

    Reference Lagrangian ``f + lambda . D + mu . g_sep + lam_x . z`` with ``D_i,k = x_i,k+1 - F(x_i,k,
    u_i,k)``; the states have no bounds, so stationarity in ``x_i,j`` (``j = 1..H``) reads
    ``grad_j + lambda_i,j-1 - A_i,j^T lambda_i,j = 0`` with ``A = dF/dx`` and ``lambda_i,H = 0``:
    solved backwards in ``j``. Exact (a triangular system with unit diagonal), not a fit.
    """
    num_agents, horizon = layout.num_agents, layout.horizon_steps
    z, p = reference_problem["x"], reference_problem["p"]
    separation = reference_problem["g"][num_agents * 3 * horizon :]
    mu = ca.SX.sym("mu", separation.numel())
    gradient = ca.gradient(reference_problem["f"] + ca.dot(mu, separation), z)
    multipliers = []
    for agent in range(num_agents):
        block = layout.agent_slice(agent).start
        lam_next = ca.SX.zeros(3)
        per_step = [None] * horizon
        for j in range(horizon, 0, -1):
            grad_j = gradient[block + 3 * (j - 1) : block + 3 * j]
            lam = -grad_j
            if j < horizon:
                x_j = z[block + 3 * (j - 1) : block + 3 * j]
                u_j = z[block + 3 * horizon + 2 * j : block + 3 * horizon + 2 * j + 2]
                a_j = ca.jacobian(game.unicycle_step_symbolic(x_j, u_j, dt_s), x_j)
                lam = lam + a_j.T @ lam_next
            per_step[j - 1] = lam
            lam_next = lam
        multipliers.extend(per_step)
    return ca.Function("recover_dynamics_multipliers", [z, p, mu], [ca.vertcat(*multipliers)])


@dataclass(frozen=True)
class FatropSolvers:
    """The stage-wise NLP as a fatrop solver; bounds (for tests) in the reference layout."""

    solver: ca.Function
    stagewise: StagewiseProblem
    reference: game.VariableLayout
    lower_x: np.ndarray
    upper_x: np.ndarray
    lower_g: np.ndarray
    upper_g: np.ndarray
    max_iterations: int

    def to_stagewise(self, primal: np.ndarray) -> np.ndarray:
        """A reference primal vector in stage-wise order (``W_k = u_k-1``)."""
        stages, layout = self.stagewise.layout, self.reference
        out = np.empty(stages.num_variables)
        out[stages.reference_of_stagewise] = primal
        horizon = layout.horizon_steps
        for agent in range(layout.num_agents):
            start = layout.agent_slice(agent).start + 3 * horizon
            controls = primal[start : start + 2 * (horizon - 1)].reshape(horizon - 1, 2)
            out[stages.previous_controls[:, 2 * agent : 2 * agent + 2]] = controls
        return out

    def solve(self, guess: np.ndarray, parameters: np.ndarray, previous) -> game._Outcome:
        """Solve from ``guess`` (reference layout). ``previous`` is unused: fatrop takes no dual start,
        and measured warm-start settings (``mu_init`` 1e-2..1e-4, small ``bound_push``/``bound_frac``,
        ``kappa_wmin``, ``lam_max``) did not reduce its iterations, some raised its failures."""
        problem, solver = self.stagewise, self.solver
        result = solver(
            x0=self.to_stagewise(guess),
            p=parameters,
            lbx=problem.lower_x,
            ubx=problem.upper_x,
            lbg=problem.lower_g,
            ubg=problem.upper_g,
        )
        stats = solver.stats()
        stagewise_primal = np.asarray(result["x"]).ravel()
        primal = stagewise_primal[problem.layout.reference_of_stagewise]
        separation = np.asarray(result["lam_g"]).ravel()[problem.layout.separation_rows]
        dynamics = np.asarray(problem.recover(primal, parameters, separation)).ravel()
        flag = int(stats.get("return_status", -1))
        iterations = int(stats.get("iter_count", 0))
        return game._Outcome(
            primal=primal,
            constraint_multipliers=np.concatenate((dynamics, separation)),
            bound_multipliers=np.asarray(result["lam_x"]).ravel()[problem.layout.reference_of_stagewise],
            iterations=iterations,
            success=bool(stats.get("success", False)),
            return_status=f"fatrop return flag {flag}",
            hit_iteration_cap=not bool(stats.get("success", False)) and iterations >= self.max_iterations,
        )


def build_fatrop_solvers(config, layout, dt_s: float, bounds: ControlBounds) -> FatropSolvers:
    """The game's NLP in stage-wise form as a fatrop solver (manual OCP structure, expanded SX)."""
    reference = game.reference_problem(config, layout, dt_s)
    stagewise = build_stagewise_problem(config, layout, dt_s, bounds, reference)
    stages = stagewise.layout
    options = {
        "expand": True,
        "print_time": False,
        "structure_detection": "manual",
        "N": layout.horizon_steps,
        "nx": list(stages.nx),
        "nu": list(stages.nu),
        "ng": list(stages.ng),
        "fatrop": {"print_level": 0, "max_iter": config.max_iterations, "tol": config.tolerance},
    }
    solver = ca.nlpsol("swap_game_fatrop", "fatrop", stagewise.problem, options)
    return FatropSolvers(
        solver, stagewise, layout, *game.reference_bounds(config, layout, bounds), config.max_iterations
    )
