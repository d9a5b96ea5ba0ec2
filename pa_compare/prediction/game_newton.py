"""The game's joint NLP solved by a structure-exploiting primal-dual interior point (``solver = "newton"``).

``pa_compare.prediction.game`` states the game and its reference formulation (IPOPT + MUMPS on the
agent-major variable vector ``z``). This module solves the *same* NLP, with the same multiplier
conventions, by its own interior-point method (compiled with numba, one call per solve) whose linear
algebra follows the stage structure of the problem instead of a general sparse LDL^T:

NLP: ``min f`` subject to the dynamics ``D = x_k+1 - F(x_k, u_k) = 0`` (multipliers ``lambda``), the
control box ``lo <= u <= hi`` (``y_lo, y_hi >= 0``), the slacks ``s >= 0`` (``y_s``) and the
separations ``c = q(x) + s - d^2 >= 0`` (``y_c``; ``q`` a pair's squared distance, convex). In
CasADi's convention (``GameSolution``) the separation multipliers are ``-y_c`` and the bound
multipliers ``y_hi - y_lo`` (controls), ``-y_s`` (slacks).

Per iteration (Newton on the primal-dual barrier equations, IPOPT's scaled error measure):

1. ``_evaluate`` computes ``f``, its gradient, ``D``, ``c``, the dynamics Jacobian blocks ``A_k, B_k``
   (block-diagonal per agent), the separation gradients and the Lagrangian Hessian directly in
   per-stage blocks; the rotation reward's derivatives come from CasADi through generated code
   (``game_newton_codegen``), the other terms are a few lines each and checked against CasADi in
   the tests.
2. The inequalities are condensed: the control box into the ``u`` diagonal; each slack (it appears in
   one separation row and its bound only) is eliminated exactly, which leaves a rank-one term
   ``sigma grad_q grad_q^T`` on the pair's positions at that step.
3. What remains is an equality-constrained QP over the stages ``k`` with state ``x_k`` (3N) and control
   ``u_k`` (2N). Two Hessian blocks couple neighbouring stages: the rotation reward (``x_k`` with
   ``x_k+1``) and the smoothness term (``u_k`` with ``u_k-1``). The first is substituted with the
   linearised dynamics ``dx_k+1 = A_k dx_k + B_k du_k + c_k`` (exact on the QP's feasible set, so the
   primal step and the reduced Hessian are unchanged); for the second ``w_k = du_k-1`` is carried in
   the Riccati state. The Riccati recursion (state 5N, control 2N) solves the QP in O(H N^3) and
   checks the inertia: the reduced Hessian is positive definite exactly when every
   ``R_k + B_k^T P_k+1 B_k`` has a Cholesky factor. If one has not, ``delta I`` is added to the primal
   Hessian (IPOPT's inertia-correction rule for ``delta``) and the recursion repeated.
4. The dynamics multipliers are recovered exactly from the state rows of the Newton system (a
   backward recursion; the states have no bounds), the others from the linearised complementarity.
5. Fraction-to-the-boundary (``max(0.99, 1 - mu)``) on primal and dual variables (``c`` is convex in
   the variables, so keeping its linearisation positive keeps ``c`` positive), then a backtracking
   Armijo line search on the l1 merit function ``f - mu sum log h + nu ||D||_1`` (``nu`` by the rule
   of Nocedal & Wright, eq. 18.36, which makes every step a descent direction).
6. Monotone barrier update (IPOPT's ``mu <- max(tol/10, min(0.2 mu, mu^1.5))`` once the barrier problem
   is solved to ``10 mu``); converged when IPOPT's scaled NLP error is below ``tolerance``, or after 5
   iterations in a row below ``1e-4`` (the reference's ``acceptable_tol``, ``acceptable_iter``).

Warm start: the shifted previous primal point and the shifted multipliers, pushed ``1e-6`` into the
interior (the reference's IPOPT warm-start settings), with ``mu`` a tenth of the start's mean
complementarity ``y h``, clipped to ``[1e-6, 0.1]`` (the shifted solution of a nearby state sits near
the central path of a small ``mu``; a start the closed loop has moved far from does not). Cold start:
``mu = 0.1`` and every inequality multiplier on the central path, ``y = mu / h``; the dynamics
multipliers then solve the state rows of stationarity. A solve that does not converge within
``max_iterations`` reports failure and the model returns the shifted previous solution, as for the
reference, except that after an episode's first solve the model lets a capped solve continue
(``continuations``, ``game.continued_solver``): measured in the lambda = 0 closed loops, newton's
extra fallbacks were solves still converging at the cap (80 iterations median, 176 at most).
Everything is deterministic and single-threaded (plain loops, no BLAS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from pa_compare.core.dynamics import ControlBounds
from pa_compare.prediction import game
from pa_compare.prediction.game_newton_terms import rotation_derivatives

# smallest warm mu; measured on replayed states: 1e-4 (the reference's mu_init) took 5 iterations, this 3
_WARM_MU = 1e-6
_COLD_MU = 0.1  # IPOPT's default mu_init
_WARM_PUSH = 1e-6  # the reference's warm_start_bound_push / warm_start_mult_bound_push
_COLD_PUSH = 1e-2  # IPOPT's default bound_push / bound_frac
_TAU_MIN = 0.99  # fraction-to-the-boundary
_KAPPA_EPS = 10.0  # the barrier problem counts as solved when its error is below kappa_eps mu
_KAPPA_MU, _THETA_MU = 0.2, 1.5
_WARM_MU_FRACTION = 0.1  # warm mu = this times the start's mean complementarity, within [_WARM_MU, _COLD_MU]
_KAPPA_SIGMA = 1e10  # multiplier safeguard: y h stays within [mu / kappa, kappa mu]
_ARMIJO = 1e-4
_MAX_BACKTRACKS = 40
_ACCEPTABLE_TOL, _ACCEPTABLE_ITER = 1e-4, 5  # the reference's acceptable_tol / acceptable_iter
_TRACE = False  # print one line per iteration; read only when running without numba (NUMBA_DISABLE_JIT=1)

#: ``status`` codes of ``_interior_point`` and the IPOPT-like names reported to the model.
STATUS_NAMES = (
    "Solve_Succeeded",
    "Solved_To_Acceptable_Level",
    "Maximum_Iterations_Exceeded",
    "Inertia_Correction_Failed",
    "Line_Search_Failed",
)


# --- evaluation ---------------------------------------------------------------------------------


@numba.njit(cache=True)
def _evaluate(X, U, Sl, goals, weights, dt, d2, pair_i, pair_j, lam, y_c, out, derivatives):
    """The objective, the constraint values and (``derivatives``) the gradient, Jacobian and Hessian.

    Stage layout: ``X`` ``(H+1, 3N)`` joint states (``X[0]`` the observed state), ``U`` ``(H, 2N)``,
    ``Sl`` ``(H+1, P)`` slacks of steps ``1..H`` (row 0 unused). ``weights`` = goal, speed, turn rate,
    acceleration, turn acceleration, slack penalty, rotation reward, rotation range. ``lam`` ``(H, 3N)``
    and ``y_c`` ``(H+1, P)`` weight the constraint Hessians. ``out`` is the tuple ``(gx, gu, gs,
    defects, sep, Q, R, S, C, E, A, B, J)`` written here; the Hessian blocks (lower and upper): ``Q_k``
    (x_k, x_k), ``R_k`` (u_k, u_k), ``S_k`` (u_k, x_k), ``C_k`` (x_k, x_k+1), ``E_k`` (u_k, u_k-1);
    ``A_k = dF/dx_k``, ``B_k = dF/du_k``, ``J[k, p]`` = ``dq/dx_k`` of pair ``p``. Returns ``f``.
    """
    gx, gu, gs, defects, sep, Q, R, S, C, E, A, B, J = out
    horizon = U.shape[0]
    num_agents = goals.shape[0]
    num_pairs = pair_i.size
    goal_w, speed_w, turn_w, acc_w, turn_acc_w = weights[0], weights[1], weights[2], weights[3], weights[4]
    slack_penalty, rotation_reward = weights[5], weights[6]
    eps2 = 0.1 * 0.1  # game.GOAL_DISTANCE_SMOOTHING_M ** 2 (checked in the tests)
    if derivatives:
        gx[:] = 0.0
        gu[:] = 0.0
        gs[:] = 0.0
        Q[:] = 0.0
        R[:] = 0.0
        S[:] = 0.0
        C[:] = 0.0
        E[:] = 0.0
        A[:] = 0.0
        B[:] = 0.0
        J[:] = 0.0
    f = 0.0
    for k in range(horizon):
        for i in range(num_agents):
            theta, v, omega = X[k, 3 * i + 2], U[k, 2 * i], U[k, 2 * i + 1]
            cos, sin = math.cos(theta), math.sin(theta)
            defects[k, 3 * i] = X[k + 1, 3 * i] - (X[k, 3 * i] + v * cos * dt)
            defects[k, 3 * i + 1] = X[k + 1, 3 * i + 1] - (X[k, 3 * i + 1] + v * sin * dt)
            defects[k, 3 * i + 2] = X[k + 1, 3 * i + 2] - (theta + omega * dt)
            f += speed_w * v * v + turn_w * omega * omega
            if derivatives:
                for a in range(3):
                    A[k, 3 * i + a, 3 * i + a] = 1.0
                A[k, 3 * i, 3 * i + 2] = -v * sin * dt
                A[k, 3 * i + 1, 3 * i + 2] = v * cos * dt
                B[k, 3 * i, 2 * i] = cos * dt
                B[k, 3 * i + 1, 2 * i] = sin * dt
                B[k, 3 * i + 2, 2 * i + 1] = dt
                gu[k, 2 * i] += 2.0 * speed_w * v
                gu[k, 2 * i + 1] += 2.0 * turn_w * omega
                R[k, 2 * i, 2 * i] += 2.0 * speed_w
                R[k, 2 * i + 1, 2 * i + 1] += 2.0 * turn_w
                if k >= 1:  # lam . D: second derivatives of -F in (theta, theta) and (v, theta)
                    lx, ly = lam[k, 3 * i], lam[k, 3 * i + 1]
                    Q[k, 3 * i + 2, 3 * i + 2] += dt * v * (lx * cos + ly * sin)
                    S[k, 2 * i, 3 * i + 2] += dt * (lx * sin - ly * cos)
            if k >= 1:  # smoothness of u_k - u_k-1
                dv = (v - U[k - 1, 2 * i]) / dt
                dw = (omega - U[k - 1, 2 * i + 1]) / dt
                f += acc_w * dv * dv + turn_acc_w * dw * dw
                if derivatives:
                    gu[k, 2 * i] += 2.0 * acc_w * dv / dt
                    gu[k - 1, 2 * i] -= 2.0 * acc_w * dv / dt
                    gu[k, 2 * i + 1] += 2.0 * turn_acc_w * dw / dt
                    gu[k - 1, 2 * i + 1] -= 2.0 * turn_acc_w * dw / dt
                    for b in range(2):
                        curvature = 2.0 * (acc_w if b == 0 else turn_acc_w) / (dt * dt)
                        R[k, 2 * i + b, 2 * i + b] += curvature
                        R[k - 1, 2 * i + b, 2 * i + b] += curvature
                        E[k, 2 * i + b, 2 * i + b] -= curvature
    for k in range(1, horizon + 1):
        for i in range(num_agents):
            ox, oy = X[k, 3 * i] - goals[i, 0], X[k, 3 * i + 1] - goals[i, 1]
            radius = math.sqrt(ox * ox + oy * oy + eps2)
            f += goal_w * radius
            if derivatives:
                gx[k, 3 * i] += goal_w * ox / radius
                gx[k, 3 * i + 1] += goal_w * oy / radius
                cube = radius * radius * radius
                Q[k, 3 * i, 3 * i] += goal_w * (1.0 / radius - ox * ox / cube)
                Q[k, 3 * i + 1, 3 * i + 1] += goal_w * (1.0 / radius - oy * oy / cube)
                Q[k, 3 * i, 3 * i + 1] -= goal_w * ox * oy / cube
                Q[k, 3 * i + 1, 3 * i] -= goal_w * ox * oy / cube
        for p in range(num_pairs):
            i, j = pair_i[p], pair_j[p]
            dx, dy = X[k, 3 * i] - X[k, 3 * j], X[k, 3 * i + 1] - X[k, 3 * j + 1]
            sep[k, p] = dx * dx + dy * dy + Sl[k, p] - d2
            f += slack_penalty * Sl[k, p]
            if derivatives:
                gs[k, p] = slack_penalty
                J[k, p, 3 * i] = 2.0 * dx
                J[k, p, 3 * i + 1] = 2.0 * dy
                J[k, p, 3 * j] = -2.0 * dx
                J[k, p, 3 * j + 1] = -2.0 * dy
                curvature = 2.0 * y_c[k, p]  # -y_c times the Hessian of q
                for a in range(2):
                    Q[k, 3 * i + a, 3 * i + a] -= curvature
                    Q[k, 3 * j + a, 3 * j + a] -= curvature
                    Q[k, 3 * i + a, 3 * j + a] += curvature
                    Q[k, 3 * j + a, 3 * i + a] += curvature
    if rotation_reward > 0.0:
        ab = np.empty(4)
        rotation_weights = weights[6:8]
        gradient = np.empty(4)
        hessian = np.empty((4, 4))
        for k in range(horizon):
            for p in range(num_pairs):
                i, j = pair_i[p], pair_j[p]
                ab[0] = X[k, 3 * j] - X[k, 3 * i]
                ab[1] = X[k, 3 * j + 1] - X[k, 3 * i + 1]
                ab[2] = X[k + 1, 3 * j] - X[k + 1, 3 * i]
                ab[3] = X[k + 1, 3 * j + 1] - X[k + 1, 3 * i + 1]
                f -= rotation_derivatives(ab, rotation_weights, gradient, hessian)
                if not derivatives:
                    continue
                # slot m = (a_x, a_y, b_x, b_y): stage k + m // 2, coordinate m % 2; d slot / d p_j = +1, d p_i = -1
                for m in range(4):
                    stage_m = k + m // 2
                    if stage_m == 0:
                        continue  # the observed state is not a variable
                    for side in range(2):
                        row = 3 * (j if side == 0 else i) + m % 2
                        sign = 1.0 if side == 0 else -1.0
                        gx[stage_m, row] -= sign * gradient[m]
                        for n2 in range(4):
                            stage_n2 = k + n2 // 2
                            if stage_n2 == 0:
                                continue
                            for side2 in range(2):
                                col = 3 * (j if side2 == 0 else i) + n2 % 2
                                value = -sign * (1.0 if side2 == 0 else -1.0) * hessian[m, n2]
                                if stage_m == stage_n2:
                                    Q[stage_m, row, col] += value
                                elif stage_m < stage_n2:
                                    C[stage_m, row, col] += value
    return f


# --- linear algebra -----------------------------------------------------------------------------


@numba.njit(cache=True)
def _cholesky(matrix, out):
    """Lower Cholesky factor of the symmetric ``matrix`` into ``out``; False if not positive definite."""
    n = matrix.shape[0]
    for j in range(n):
        total = matrix[j, j]
        for m in range(j):
            total -= out[j, m] * out[j, m]
        if not total > 0.0:
            return False
        diagonal = math.sqrt(total)
        out[j, j] = diagonal
        for i in range(j + 1, n):
            total = matrix[i, j]
            for m in range(j):
                total -= out[i, m] * out[j, m]
            out[i, j] = total / diagonal
        for i in range(j):
            out[i, j] = 0.0
    return True


@numba.njit(cache=True)
def _cholesky_solve(factor, rhs):
    """Solve ``L L^T X = rhs`` in place (``rhs`` ``(n, m)``)."""
    n, m = rhs.shape
    for col in range(m):
        for i in range(n):
            total = rhs[i, col]
            for j in range(i):
                total -= factor[i, j] * rhs[j, col]
            rhs[i, col] = total / factor[i, i]
        for i in range(n - 1, -1, -1):
            total = rhs[i, col]
            for j in range(i + 1, n):
                total -= factor[j, i] * rhs[j, col]
            rhs[i, col] = total / factor[i, i]


@numba.njit(cache=True)
def _riccati(Q, R, S, E, A, B, q, r, c, num_agents, gains, feedforward):
    """Backward Riccati recursion of the stage QP; False when a control block is not positive definite.

    Stage ``k = 0..H-1``: Riccati state ``xi_k = (dx_k, w_k)`` (3N + 2N, ``w_k = du_k-1``), control
    ``du_k`` (2N); cost ``1/2 dx^T Q_k dx + du^T (S_k dx + E_k w) + 1/2 du^T R_k du + q_k.dx + r_k.du``,
    terminal ``1/2 dx^T Q_H dx + q_H.dx``; dynamics ``dx_k+1 = A_k dx_k + B_k du_k + c_k``,
    ``w_k+1 = du_k``, ``A_k`` and ``B_k`` block-diagonal per agent (3 x 3, 3 x 2); ``xi_0 = 0``.
    Writes ``du_k = gains[k] xi_k + feedforward[k]``.
    """
    horizon = R.shape[0]
    nx, nu = 3 * num_agents, 2 * num_agents
    ns = nx + nu
    P = np.zeros((ns, ns))
    p = np.zeros(ns)
    for row in range(nx):  # P[:nx, :nx] = Q[H], p[:nx] = q[H] (loops: a slice assignment compiles numba's
        # shape-mismatch error message, seconds of a cold compilation)
        for col in range(nx):
            P[row, col] = Q[horizon, row, col]
        p[row] = q[horizon, row]
    U = np.empty((ns, nu))
    G = np.empty((nu, nu))
    N = np.empty((nu, ns + 1))
    Pc = np.empty(ns)
    PA = np.empty((nx, nx))
    factor = np.zeros((nu, nu))
    new_P = np.empty((ns, ns))
    new_p = np.empty(ns)
    for k in range(horizon - 1, -1, -1):
        for i in range(num_agents):  # U = P B_hat, B_hat = [B; I]
            for b in range(2):
                col = 2 * i + b
                for row in range(ns):
                    total = P[row, nx + col]
                    for a in range(3):
                        total += P[row, 3 * i + a] * B[k, 3 * i + a, col]
                    U[row, col] = total
        for row in range(ns):  # Pc = P c_hat + p, c_hat = [c; 0]
            total = p[row]
            for col in range(nx):
                total += P[row, col] * c[k, col]
            Pc[row] = total
        for m in range(nu):  # G = R + B_hat^T P B_hat ; g = r + B_hat^T Pc (last column of N)
            agent = m // 2
            for n2 in range(nu):
                total = R[k, m, n2] + U[nx + m, n2]
                for a in range(3):
                    total += B[k, 3 * agent + a, m] * U[3 * agent + a, n2]
                G[m, n2] = total
            total = r[k, m] + Pc[nx + m]
            for a in range(3):
                total += B[k, 3 * agent + a, m] * Pc[3 * agent + a]
            N[m, ns] = total
        for m in range(nu):  # N = [S + U_x^T A, E]
            for i in range(num_agents):
                for b in range(3):
                    total = S[k, m, 3 * i + b]
                    for a in range(3):
                        total += U[3 * i + a, m] * A[k, 3 * i + a, 3 * i + b]
                    N[m, 3 * i + b] = total
            for n2 in range(nu):
                N[m, nx + n2] = E[k, m, n2]
        for m in range(nu):
            for n2 in range(m):
                average = 0.5 * (G[m, n2] + G[n2, m])
                G[m, n2] = average
                G[n2, m] = average
        if not _cholesky(G, factor):
            return False
        Y = N.copy()  # G^-1 [N | g]
        _cholesky_solve(factor, Y)
        for m in range(nu):
            for col in range(ns):
                gains[k, m, col] = -Y[m, col]
            feedforward[k, m] = -Y[m, ns]
        if k == 0:
            break
        # P <- [[Q + A^T P_xx A, 0], [0, 0]] - N^T G^-1 N ; p <- [q + A^T Pc_x, 0] - N^T G^-1 g
        for row in range(nx):
            for i in range(num_agents):
                for b in range(3):
                    total = 0.0
                    for a in range(3):
                        total += P[row, 3 * i + a] * A[k, 3 * i + a, 3 * i + b]
                    PA[row, 3 * i + b] = total
        new_P[:] = 0.0
        new_p[:] = 0.0
        for i in range(num_agents):
            for a in range(3):
                row = 3 * i + a
                total = q[k, row]
                for a2 in range(3):
                    total += A[k, 3 * i + a2, row] * Pc[3 * i + a2]
                new_p[row] = total
                for col in range(nx):
                    total = Q[k, row, col]
                    for a2 in range(3):
                        total += A[k, 3 * i + a2, row] * PA[3 * i + a2, col]
                    new_P[row, col] = total
        for row in range(ns):
            total = 0.0
            for m in range(nu):
                total += N[m, row] * Y[m, ns]
            new_p[row] -= total
            for col in range(row + 1):
                total = 0.0
                for m in range(nu):
                    total += N[m, row] * Y[m, col]
                new_P[row, col] = 0.5 * (new_P[row, col] + new_P[col, row]) - total
        for row in range(ns):
            for col in range(row + 1):
                P[row, col] = new_P[row, col]
                P[col, row] = new_P[row, col]
            p[row] = new_p[row]
    return True


@numba.njit(cache=True)
def _forward(A, B, c, gains, feedforward, num_agents, dx, du):
    """The forward pass: ``du_k`` from the gains, ``dx_k+1`` from the linearised dynamics (``dx_0 = 0``)."""
    horizon = gains.shape[0]
    nx, nu = 3 * num_agents, 2 * num_agents
    xi = np.zeros(nx + nu)
    dx[0, :] = 0.0
    for k in range(horizon):
        for m in range(nu):
            total = feedforward[k, m]
            for col in range(nx + nu):
                total += gains[k, m, col] * xi[col]
            du[k, m] = total
        for i in range(num_agents):
            for a in range(3):
                row = 3 * i + a
                total = c[k, row]
                for b in range(3):
                    total += A[k, row, 3 * i + b] * xi[3 * i + b]
                for b in range(2):
                    total += B[k, row, 2 * i + b] * du[k, 2 * i + b]
                dx[k + 1, row] = total
        for row in range(nx):
            xi[row] = dx[k + 1, row]
        for m in range(nu):
            xi[nx + m] = du[k, m]


@numba.njit(cache=True)
def _hessian_times_states(Q, S, C, dx, du, k, out):
    """``out`` = the ``x_k`` rows of the Lagrangian Hessian times the step ``(dx, du)``."""
    horizon = du.shape[0]
    nx = dx.shape[1]
    for row in range(nx):
        total = 0.0
        for col in range(nx):
            total += Q[k, row, col] * dx[k, col]
            if k < horizon:
                total += C[k, row, col] * dx[k + 1, col]
            if k > 1:
                total += C[k - 1, col, row] * dx[k - 1, col]
        if k < horizon:
            for m in range(du.shape[1]):
                total += S[k, m, row] * du[k, m]
        out[row] = total


@numba.njit(cache=True)
def _newton_step(blocks, gradients, values, pair_i, pair_j, U, Sl, lower, upper, y, mu, delta, steps):
    """The primal-dual Newton step with primal regularisation ``delta``; False on wrong inertia.

    ``blocks`` = ``(Q, R, S, C, E, A, B, J)`` (``_evaluate``), ``gradients`` = ``(gx, gu, gs)``, ``values``
    = ``(defects, sep)``, ``y`` = ``(lam, y_lo, y_hi, y_s, y_c)``. Writes ``steps`` = ``(dX, dU, dS,
    lam_new, dy_lo, dy_hi, dy_s, dy_c)``: the primal step, the new dynamics multipliers and the other
    multipliers' steps.
    """
    Qh, Rh, Sh, C, E, A, B, J = blocks
    gx, gu, gs = gradients
    defects, sep = values
    lam, y_lo, y_hi, y_s, y_c = y
    dX, dU, dS, lam_new, dy_lo, dy_hi, dy_s, dy_c = steps
    horizon, nu = U.shape
    nx = gx.shape[1]
    num_agents = nx // 3
    num_pairs = pair_i.size
    Q = Qh.copy()
    R = Rh.copy()
    S = Sh.copy()
    q = gx.copy()
    r = np.empty((horizon, nu))
    c = np.empty((horizon, nx))
    sigma_lo = np.empty((horizon, nu))
    sigma_hi = np.empty((horizon, nu))
    for k in range(horizon):
        for m in range(nu):
            h_lo, h_hi = U[k, m] - lower[m], upper[m] - U[k, m]
            sigma_lo[k, m] = y_lo[k, m] / h_lo
            sigma_hi[k, m] = y_hi[k, m] / h_hi
            R[k, m, m] += sigma_lo[k, m] + sigma_hi[k, m] + delta
            r[k, m] = gu[k, m] - mu / h_lo + mu / h_hi
        for j in range(nx):
            c[k, j] = -defects[k, j]
    for k in range(1, horizon + 1):
        for j in range(nx):
            Q[k, j, j] += delta
    # the separations with their slacks eliminated: sigma_e grad_q grad_q^T on the pair's positions
    sigma_s = np.zeros((horizon + 1, num_pairs))
    sigma_c = np.zeros((horizon + 1, num_pairs))
    g_s = np.zeros((horizon + 1, num_pairs))
    for k in range(1, horizon + 1):
        for p in range(num_pairs):
            sigma_s[k, p] = y_s[k, p] / Sl[k, p]
            sigma_c[k, p] = y_c[k, p] / sep[k, p]
            g_s[k, p] = gs[k, p] - mu / Sl[k, p] - mu / sep[k, p]
            ratio = sigma_c[k, p] / (sigma_s[k, p] + sigma_c[k, p])
            weight = sigma_s[k, p] * ratio
            linear = -mu / sep[k, p] - ratio * g_s[k, p]
            for side in range(2):
                for a in range(2):
                    row = 3 * (pair_i[p] if side == 0 else pair_j[p]) + a
                    q[k, row] += linear * J[k, p, row]
                    for side2 in range(2):
                        for b in range(2):
                            col = 3 * (pair_i[p] if side2 == 0 else pair_j[p]) + b
                            Q[k, row, col] += weight * J[k, p, row] * J[k, p, col]
    # the rotation coupling x_k -- x_k+1 substituted with the linearised dynamics
    for k in range(1, horizon):
        for row in range(nx):
            for col in range(nx):  # (C A)[row, col], A block-diagonal
                agent = col // 3
                total = 0.0
                for b in range(3):
                    total += C[k, row, 3 * agent + b] * A[k, 3 * agent + b, col]
                Q[k, row, col] += total
                Q[k, col, row] += total
            total = 0.0
            for col in range(nx):
                total += C[k, row, col] * c[k, col]
            q[k, row] += total
        for m in range(nu):  # (B^T C^T)[m, row]
            agent = m // 2
            for row in range(nx):
                total = 0.0
                for a in range(3):
                    total += B[k, 3 * agent + a, m] * C[k, row, 3 * agent + a]
                S[k, m, row] += total
    gains = np.empty((horizon, nu, nx + nu))
    feedforward = np.empty((horizon, nu))
    if not _riccati(Q, R, S, E, A, B, q, r, c, num_agents, gains, feedforward):
        return False
    _forward(A, B, c, gains, feedforward, num_agents, dX, dU)
    for k in range(horizon):
        for m in range(nu):
            dy_lo[k, m] = mu / (U[k, m] - lower[m]) - y_lo[k, m] - sigma_lo[k, m] * dU[k, m]
            dy_hi[k, m] = mu / (upper[m] - U[k, m]) - y_hi[k, m] + sigma_hi[k, m] * dU[k, m]
    # slack and separation steps, and the separations' part of the state rows
    extra = np.zeros((horizon + 1, nx))
    for k in range(1, horizon + 1):
        for p in range(num_pairs):
            i, j = pair_i[p], pair_j[p]
            dq = 0.0
            for a in range(2):
                dq += J[k, p, 3 * i + a] * dX[k, 3 * i + a] + J[k, p, 3 * j + a] * dX[k, 3 * j + a]
            ds = -(g_s[k, p] + sigma_c[k, p] * dq) / (sigma_s[k, p] + sigma_c[k, p])
            dS[k, p] = ds
            dc = dq + ds
            dy_s[k, p] = mu / Sl[k, p] - y_s[k, p] - sigma_s[k, p] * ds
            dy_c[k, p] = mu / sep[k, p] - y_c[k, p] - sigma_c[k, p] * dc
            weight = sigma_c[k, p] * dc - mu / sep[k, p]
            for a in range(2):
                extra[k, 3 * i + a] += weight * J[k, p, 3 * i + a]
                extra[k, 3 * j + a] += weight * J[k, p, 3 * j + a]
    # dynamics multipliers from the state rows: rows_k + lam_k-1 - A_k^T lam_k = 0, lam_H = 0
    rows = np.empty(nx)
    for k in range(horizon, 0, -1):
        _hessian_times_states(Qh, Sh, C, dX, dU, k, rows)
        for i in range(num_agents):
            for b in range(3):
                col = 3 * i + b
                total = -(rows[col] + delta * dX[k, col] + gx[k, col] + extra[k, col])
                if k < horizon:
                    for a in range(3):
                        total += A[k, 3 * i + a, col] * lam_new[k, 3 * i + a]
                lam_new[k - 1, col] = total
    return True


@numba.njit(cache=True)
def _state_row_multipliers(gx, A, J, y_c, pair_i, pair_j, lam):
    """``lam`` ``(H, 3N)``: the dynamics multipliers that make the state rows stationary for ``y_c``."""
    horizon, nx = lam.shape
    rows = np.empty(nx)
    for k in range(horizon, 0, -1):
        for col in range(nx):
            rows[col] = gx[k, col]
        for p in range(pair_i.size):
            for a in range(2):
                for agent in (pair_i[p], pair_j[p]):
                    rows[3 * agent + a] -= y_c[k, p] * J[k, p, 3 * agent + a]
        for col in range(nx):
            total = -rows[col]
            if k < horizon:
                agent = col // 3
                for a in range(3):
                    total += A[k, 3 * agent + a, col] * lam[k, 3 * agent + a]
            lam[k - 1, col] = total


@numba.njit(cache=True)
def _step_to_boundary(values, step, tau, sign):
    """Largest ``alpha <= 1`` with ``values + alpha sign step >= (1 - tau) values`` (``values > 0``).

    ``sign`` is 1.0 or -1.0: -1.0 stands for the negated step without an array for it (the negation is
    exact). Always passed (an omitted default would be a second compiled signature).
    """
    alpha = 1.0
    flat_v, flat_s = values.ravel(), step.ravel()
    for n in range(flat_v.size):
        signed = sign * flat_s[n]
        if signed < 0.0:
            alpha = min(alpha, -tau * flat_v[n] / signed)
    return alpha


# Loops instead of numpy array expressions in the interior-point loop: each array expression is a
# broadcasting loop nest with a temporary, and their number made ``_interior_point`` the largest part of
# the module's cold compilation (issue 14). The sums run over the rows ``first..`` in C order from 0.0,
# as numba's ``np.sum`` does, and every element is the same expression: the values are bit-identical.


@numba.njit(cache=True)
def _sum_of_products(a, b, first):
    """``np.sum(a[first:] * b[first:])`` of two 2-D arrays of one shape."""
    total = 0.0
    for row in range(first, a.shape[0]):
        for col in range(a.shape[1]):
            total += a[row, col] * b[row, col]
    return total


@numba.njit(cache=True)
def _sum_of_ratios(a, b, first):
    """``np.sum(a[first:] / b[first:])`` of two 2-D arrays of one shape."""
    total = 0.0
    for row in range(first, a.shape[0]):
        for col in range(a.shape[1]):
            total += a[row, col] / b[row, col]
    return total


@numba.njit(cache=True)
def _sum_of_weighted_squares(y, h, d, first):
    """``np.sum(y[first:] / h[first:] * d[first:] ** 2)`` of 2-D arrays of one shape."""
    total = 0.0
    for row in range(first, y.shape[0]):
        for col in range(y.shape[1]):
            total += y[row, col] / h[row, col] * (d[row, col] * d[row, col])
    return total


@numba.njit(cache=True)
def _sum_of_abs(a):
    """``np.sum(np.abs(a))`` of a 2-D array."""
    total = 0.0
    for row in range(a.shape[0]):
        for col in range(a.shape[1]):
            total += abs(a[row, col])
    return total


@numba.njit(cache=True)
def _scaled_step(out, x, alpha, d, first):
    """``out[first:] = x[first:] + alpha * d[first:]`` (2-D arrays of one shape; ``out`` may be ``x``)."""
    for row in range(first, x.shape[0]):
        for col in range(x.shape[1]):
            out[row, col] = x[row, col] + alpha * d[row, col]


@numba.njit(cache=True)
def _copy_rows(out, x, first):
    """``out[first:] = x[first:]`` (2-D arrays of one shape)."""
    for row in range(first, x.shape[0]):
        for col in range(x.shape[1]):
            out[row, col] = x[row, col]


@numba.njit(cache=True)
def _barrier_sum(U, Sl, sep, lower, upper):
    """``sum log h`` over every inequality; ``-inf`` if one is not strictly positive."""
    total = 0.0
    horizon, nu = U.shape
    for k in range(horizon):
        for m in range(nu):
            h_lo, h_hi = U[k, m] - lower[m], upper[m] - U[k, m]
            if not (h_lo > 0.0 and h_hi > 0.0):
                return -np.inf
            total += math.log(h_lo) + math.log(h_hi)
    for k in range(1, Sl.shape[0]):
        for p in range(Sl.shape[1]):
            if not (Sl[k, p] > 0.0 and sep[k, p] > 0.0):
                return -np.inf
            total += math.log(Sl[k, p]) + math.log(sep[k, p])
    return total


@numba.njit(cache=True)
def _safeguard(y, h, mu):
    """IPOPT's kappa_sigma safeguard: ``y`` clipped to ``[mu / (kappa h), kappa mu / h]``."""
    for row in range(y.shape[0]):
        for col in range(y.shape[1]):
            y[row, col] = min(max(y[row, col], mu / (_KAPPA_SIGMA * h[row, col])), _KAPPA_SIGMA * mu / h[row, col])


@numba.njit(cache=True)
def _interior_point(
    X, U, Sl, lam, y_lo, y_hi, y_s, y_c, goals, weights, dt, d2, pair_i, pair_j, lower, upper, mu, tol, max_iter, cold
):
    """The interior-point loop (module docstring); updates the primal and dual arrays in place.

    Returns ``(status, iterations)``, ``status`` an index into ``STATUS_NAMES``.
    """
    horizon, nu = U.shape
    nx = X.shape[1]
    num_pairs = pair_i.size
    gx, gu, gs = np.zeros((horizon + 1, nx)), np.zeros((horizon, nu)), np.zeros((horizon + 1, num_pairs))
    defects, sep = np.zeros((horizon, nx)), np.ones((horizon + 1, num_pairs))
    Q, R, S = np.zeros((horizon + 1, nx, nx)), np.zeros((horizon, nu, nu)), np.zeros((horizon, nu, nx))
    C, E = np.zeros((horizon, nx, nx)), np.zeros((horizon, nu, nu))
    A, B, J = np.zeros((horizon, nx, nx)), np.zeros((horizon, nx, nu)), np.zeros((horizon + 1, num_pairs, nx))
    out = (gx, gu, gs, defects, sep, Q, R, S, C, E, A, B, J)
    dX, dU, dS = np.zeros((horizon + 1, nx)), np.zeros((horizon, nu)), np.zeros((horizon + 1, num_pairs))
    lam_new, dy_lo, dy_hi = np.zeros((horizon, nx)), np.zeros((horizon, nu)), np.zeros((horizon, nu))
    dy_s, dy_c = np.zeros((horizon + 1, num_pairs)), np.zeros((horizon + 1, num_pairs))
    steps = (dX, dU, dS, lam_new, dy_lo, dy_hi, dy_s, dy_c)
    trial_out = (
        gx.copy(),
        gu.copy(),
        gs.copy(),
        defects.copy(),
        sep.copy(),
        Q[:1],
        R[:1],
        S[:1],
        C[:1],
        E[:1],
        A[:1],
        B[:1],
        J[:1],
    )
    Xt, Ut, St = X.copy(), U.copy(), Sl.copy()
    # runtime values, not the literals True/False and 0/1: numba compiles a function once per literal
    # argument value (two _evaluate, the module's second-largest function, and two of every helper)
    row0 = horizon - horizon
    row1 = row0 + 1
    with_derivatives = row0 == 0
    h_lo, h_hi = np.empty((horizon, nu)), np.empty((horizon, nu))
    if cold:
        _evaluate(X, U, Sl, goals, weights, dt, d2, pair_i, pair_j, lam, y_c, out, with_derivatives)
        _state_row_multipliers(gx, A, J, y_c, pair_i, pair_j, lam)
    nu_merit = 0.0
    delta_last = 0.0
    acceptable = 0
    iterations = 0
    num_ineq = 2 * horizon * nu + 2 * horizon * num_pairs
    while True:
        f = _evaluate(X, U, Sl, goals, weights, dt, d2, pair_i, pair_j, lam, y_c, out, with_derivatives)
        for k in range(horizon):
            for m in range(nu):
                h_lo[k, m] = U[k, m] - lower[m]
                h_hi[k, m] = upper[m] - U[k, m]
        # the NLP error: IPOPT's scaled dual infeasibility, constraint violation and complementarity
        dual = 0.0
        for k in range(1, horizon + 1):
            for col in range(nx):
                total = gx[k, col] + lam[k - 1, col]
                if k < horizon:
                    agent = col // 3
                    for a in range(3):
                        total -= A[k, 3 * agent + a, col] * lam[k, 3 * agent + a]
                for p in range(num_pairs):
                    total -= y_c[k, p] * J[k, p, col]
                dual = max(dual, abs(total))
            for p in range(num_pairs):
                dual = max(dual, abs(gs[k, p] - y_c[k, p] - y_s[k, p]))
        for k in range(horizon):
            for m in range(nu):
                total = gu[k, m] + y_hi[k, m] - y_lo[k, m]
                agent = m // 2
                for a in range(3):
                    total -= B[k, 3 * agent + a, m] * lam[k, 3 * agent + a]
                dual = max(dual, abs(total))
        primal = np.max(np.abs(defects))
        ineq_l1 = np.sum(y_lo) + np.sum(y_hi) + np.sum(y_s[1:]) + np.sum(y_c[1:])
        s_d = max(100.0, (_sum_of_abs(lam) + ineq_l1) / (lam.size + num_ineq)) / 100.0
        s_c = max(100.0, ineq_l1 / num_ineq) / 100.0
        complementarity = 0.0
        barrier_complementarity = 0.0
        for k in range(horizon):
            for m in range(nu):
                for product in (y_lo[k, m] * h_lo[k, m], y_hi[k, m] * h_hi[k, m]):
                    complementarity = max(complementarity, abs(product))
                    barrier_complementarity = max(barrier_complementarity, abs(product - mu))
        for k in range(1, horizon + 1):
            for p in range(num_pairs):
                for product in (y_s[k, p] * Sl[k, p], y_c[k, p] * sep[k, p]):
                    complementarity = max(complementarity, abs(product))
                    barrier_complementarity = max(barrier_complementarity, abs(product - mu))
        error = max(dual / s_d, primal, complementarity / s_c)
        if error <= tol:
            return 0, iterations
        acceptable = acceptable + 1 if error <= _ACCEPTABLE_TOL else 0
        if acceptable >= _ACCEPTABLE_ITER:
            return 1, iterations
        if iterations >= max_iter:
            return 2, iterations
        while mu > tol / 10.0 and max(dual / s_d, primal, barrier_complementarity / s_c) <= _KAPPA_EPS * mu:
            mu = max(tol / 10.0, min(_KAPPA_MU * mu, mu**_THETA_MU))
            barrier_complementarity = 0.0
            for k in range(horizon):
                for m in range(nu):
                    barrier_complementarity = max(
                        barrier_complementarity,
                        abs(y_lo[k, m] * h_lo[k, m] - mu),
                        abs(y_hi[k, m] * h_hi[k, m] - mu),
                    )
            for k in range(1, horizon + 1):
                for p in range(num_pairs):
                    barrier_complementarity = max(
                        barrier_complementarity, abs(y_s[k, p] * Sl[k, p] - mu), abs(y_c[k, p] * sep[k, p] - mu)
                    )
        iterations += 1
        # the Newton step, with IPOPT's inertia correction
        delta = 0.0
        blocks = (Q, R, S, C, E, A, B, J)
        while not _newton_step(
            blocks, (gx, gu, gs), (defects, sep), pair_i, pair_j, U, Sl, lower, upper,
            (lam, y_lo, y_hi, y_s, y_c), mu, delta, steps,
        ):  # fmt: skip
            if delta == 0.0:
                delta = 1e-4 if delta_last == 0.0 else max(1e-20, delta_last / 3.0)
            else:
                delta *= 100.0 if delta_last == 0.0 else 8.0
            if delta > 1e40:
                return 3, iterations
        if delta > 0.0:
            delta_last = delta
        # fraction to the boundary (the linearised separation bounds the convex one from below)
        tau = max(_TAU_MIN, 1.0 - mu)
        dc = np.zeros((horizon + 1, num_pairs))
        for k in range(1, horizon + 1):
            for p in range(num_pairs):
                total = dS[k, p]
                for col in range(nx):
                    total += J[k, p, col] * dX[k, col]
                dc[k, p] = total
        alpha = min(
            _step_to_boundary(h_lo, dU, tau, 1.0),
            _step_to_boundary(h_hi, dU, tau, -1.0),
            _step_to_boundary(Sl[1:], dS[1:], tau, 1.0),
            _step_to_boundary(sep[1:], dc[1:], tau, 1.0),
        )
        alpha_dual = min(
            _step_to_boundary(y_lo, dy_lo, tau, 1.0),
            _step_to_boundary(y_hi, dy_hi, tau, 1.0),
            _step_to_boundary(y_s[1:], dy_s[1:], tau, 1.0),
            _step_to_boundary(y_c[1:], dy_c[1:], tau, 1.0),
        )
        # l1 merit; directional derivative of its barrier part and the curvature along the step
        slope = _sum_of_products(gx, dX, row1) + _sum_of_products(gu, dU, row0) + _sum_of_products(gs, dS, row1)
        slope -= mu * (
            _sum_of_ratios(dU, h_lo, row0)
            - _sum_of_ratios(dU, h_hi, row0)
            + _sum_of_ratios(dS, Sl, row1)
            + _sum_of_ratios(dc, sep, row1)
        )
        infeasibility = _sum_of_abs(defects)
        if infeasibility > 0.0:
            curvature = delta * (_sum_of_products(dX, dX, row0) + _sum_of_products(dU, dU, row0))
            box = 0.0  # np.sum((y_lo / h_lo + y_hi / h_hi) * dU * dU)
            for k in range(horizon):
                for m in range(nu):
                    box += (y_lo[k, m] / h_lo[k, m] + y_hi[k, m] / h_hi[k, m]) * dU[k, m] * dU[k, m]
            curvature += box
            curvature += _sum_of_weighted_squares(y_s, Sl, dS, row1) + _sum_of_weighted_squares(y_c, sep, dc, row1)
            rows = np.empty(nx)
            for k in range(1, horizon + 1):
                _hessian_times_states(Q, S, C, dX, dU, k, rows)
                total = 0.0  # np.sum(rows * dX[k])
                for col in range(nx):
                    total += rows[col] * dX[k, col]
                curvature += total
            for k in range(horizon):  # the u rows: R du + S dx + E du_k-1 (+ E^T du_k+1)
                for m in range(nu):
                    total = 0.0
                    for n2 in range(nu):
                        total += R[k, m, n2] * dU[k, n2]
                        if k >= 1:
                            total += E[k, m, n2] * dU[k - 1, n2]
                        if k + 1 < horizon:
                            total += E[k + 1, n2, m] * dU[k + 1, n2]
                    for col in range(nx):
                        total += S[k, m, col] * dX[k, col]
                    curvature += total * dU[k, m]
            required = (slope + 0.5 * max(curvature, 0.0)) / (0.5 * infeasibility)
            if nu_merit < required:
                nu_merit = required + 1.0
        directional = slope - nu_merit * infeasibility
        merit0 = f - mu * _barrier_sum(U, Sl, sep, lower, upper) + nu_merit * infeasibility
        accepted = False
        if _TRACE:
            print("  alpha_max", alpha, "box", _step_to_boundary(h_lo, dU, tau, 1.0), _step_to_boundary(h_hi, dU, tau, -1.0),
                  "slack", _step_to_boundary(Sl[1:], dS[1:], tau, 1.0), "sep", _step_to_boundary(sep[1:], dc[1:], tau, 1.0),
                  "directional", directional, "nu", nu_merit, "max|dX|", np.max(np.abs(dX)), "max|dU|", np.max(np.abs(dU)))  # fmt: skip
        for _ in range(_MAX_BACKTRACKS):
            _scaled_step(Xt, X, alpha, dX, row1)
            _scaled_step(Ut, U, alpha, dU, row0)
            _scaled_step(St, Sl, alpha, dS, row1)
            f_t = _evaluate(
                Xt, Ut, St, goals, weights, dt, d2, pair_i, pair_j, lam, y_c, trial_out, not with_derivatives
            )
            barrier = _barrier_sum(Ut, St, trial_out[4], lower, upper)
            if barrier > -np.inf:
                merit_t = f_t - mu * barrier + nu_merit * _sum_of_abs(trial_out[3])
                if merit_t <= merit0 + _ARMIJO * alpha * directional:
                    accepted = True
                    break
            alpha *= 0.5
        if _TRACE:
            print(iterations, "error", error, "mu", mu, "delta", delta, "alpha", alpha, "alpha_dual", alpha_dual,
                  "primal", primal, "dual", dual / s_d, "compl", complementarity / s_c, "accepted", accepted)  # fmt: skip
        if not accepted:
            return 4, iterations
        _copy_rows(X, Xt, row1)
        _copy_rows(U, Ut, row0)
        _copy_rows(Sl, St, row1)
        for k in range(horizon):  # lam += alpha * (lam_new - lam)
            for col in range(nx):
                lam[k, col] += alpha * (lam_new[k, col] - lam[k, col])
        _scaled_step(y_lo, y_lo, alpha_dual, dy_lo, row0)
        _scaled_step(y_hi, y_hi, alpha_dual, dy_hi, row0)
        _scaled_step(y_s, y_s, alpha_dual, dy_s, row1)
        _scaled_step(y_c, y_c, alpha_dual, dy_c, row1)
        for k in range(horizon):
            for m in range(nu):
                h_lo[k, m] = U[k, m] - lower[m]
                h_hi[k, m] = upper[m] - U[k, m]
        _safeguard(y_lo, h_lo, mu)
        _safeguard(y_hi, h_hi, mu)
        _safeguard(y_s[1:], Sl[1:].copy(), mu)
        _safeguard(y_c[1:], trial_out[4][1:].copy(), mu)


# --- the solver object --------------------------------------------------------------------------


@dataclass(frozen=True)
class NewtonSolvers:
    """The reference NLP with this module's interior point; bounds (for tests) in the reference layout.

    ``x_index[k, 3 i + a]`` (``k = 1..H``, row 0 is -1), ``u_index[k, 2 i + b]``, ``s_index[k, p]``
    (``k = 1..H``), ``dyn_row[k, 3 i + a]`` and ``sep_row[k, p]`` map the stage arrays to the reference
    variable and constraint vectors (``game.VariableLayout``).
    """

    layout: game.VariableLayout
    weights: np.ndarray  # (8,) in _evaluate's order
    dt_s: float
    separation_sq: float
    bounds_low: np.ndarray  # (2N,) joint control box
    bounds_high: np.ndarray
    x_index: np.ndarray
    u_index: np.ndarray
    s_index: np.ndarray
    dyn_row: np.ndarray
    sep_row: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    lower_x: np.ndarray
    upper_x: np.ndarray
    lower_g: np.ndarray
    upper_g: np.ndarray
    max_iterations: int
    tolerance: float

    def solve(self, guess: np.ndarray, parameters: np.ndarray, previous, continuations: int = 0) -> game._Outcome:
        """Solve from ``guess`` (reference layout); with ``previous`` (converged), warm-start its shifted multipliers.

        ``continuations``: a solve that reaches ``max_iterations`` goes on from its current primal-dual
        iterate (barrier parameter, multipliers, merit penalty and all) for up to this many more times
        ``max_iterations``; the iterates are those of one uninterrupted run with the larger cap, so a
        solve that converges within ``max_iterations`` is bit for bit the same with any value.
        """
        if not isinstance(continuations, (int, np.integer)) or isinstance(continuations, bool) or continuations < 0:
            raise ValueError(f"continuations: expected an integer >= 0, got {continuations!r}")
        layout = self.layout
        n, horizon, num_pairs = layout.num_agents, layout.horizon_steps, len(layout.pairs)
        guess = np.asarray(guess, dtype=float)
        parameters = np.asarray(parameters, dtype=float)
        warm = previous is not None
        push = _WARM_PUSH if warm else _COLD_PUSH
        X = np.empty((horizon + 1, 3 * n))
        X[0] = parameters[: 3 * n]
        X[1:] = guess[self.x_index[1:]]
        goals = parameters[3 * n :].reshape(n, 2).copy()
        low, high = self.bounds_low, self.bounds_high
        span = high - low
        U = np.clip(
            guess[self.u_index],
            low + np.minimum(push * np.maximum(1.0, np.abs(low)), push * span),
            high - np.minimum(push * np.maximum(1.0, np.abs(high)), push * span),
        )
        # slacks and separations strictly positive: push the slack, then raise it where c is too small
        Sl = np.ones((horizon + 1, num_pairs))
        slacks = np.maximum(guess[self.s_index[1:]], push)
        positions = X[1:].reshape(horizon, n, 3)[:, :, :2]
        gaps = np.sum((positions[:, self.pair_i] - positions[:, self.pair_j]) ** 2, axis=-1)
        Sl[1:] = slacks + np.maximum(push - (gaps + slacks - self.separation_sq), 0.0)
        h_lo, h_hi = U - low, high - U
        h_c = np.ones((horizon + 1, num_pairs))
        h_c[1:] = gaps + Sl[1:] - self.separation_sq
        if warm:
            lam_x = game.shift_variables(previous.bound_multipliers, layout)
            lam_g = game.shift_constraints(previous.constraint_multipliers, layout)
            y_lo = np.maximum(-lam_x[self.u_index], push)
            y_hi = np.maximum(lam_x[self.u_index], push)
            y_s, y_c = np.ones((horizon + 1, num_pairs)), np.ones((horizon + 1, num_pairs))
            y_s[1:] = np.maximum(-lam_x[self.s_index[1:]], push)
            y_c[1:] = np.maximum(-lam_g[self.sep_row[1:]], push)
            lam = lam_g[self.dyn_row]
            # barrier parameter from the start's mean complementarity: the shifted solution of a nearby
            # state is close to the central path of a small mu (products ~1e-7); one the closed loop has
            # moved far from has products up to ~400, where a small mu makes every step hug the
            # boundary (measured: 60 iterations of steps ~1e-4)
            products = np.concatenate(
                [(y_lo * h_lo).ravel(), (y_hi * h_hi).ravel(), (y_s[1:] * Sl[1:]).ravel(), (y_c[1:] * h_c[1:]).ravel()]
            )
            mu = float(np.clip(_WARM_MU_FRACTION * np.mean(products), _WARM_MU, _COLD_MU))
        else:
            # every multiplier on the central path, y h = mu (IPOPT's start, every bound multiplier 1,
            # weights every separation with 1 and makes the Hessian of far-apart pairs indefinite:
            # -y_c times the Hessian of q)
            mu = _COLD_MU
            y_lo, y_hi = mu / h_lo, mu / h_hi
            y_s, y_c = np.ones((horizon + 1, num_pairs)), np.ones((horizon + 1, num_pairs))
            y_s[1:] = mu / Sl[1:]
            y_c[1:] = mu / h_c[1:]
            lam = np.zeros((horizon, 3 * n))
        status, iterations = _interior_point(
            X, U, Sl, lam, y_lo, y_hi, y_s, y_c, goals, self.weights, self.dt_s, self.separation_sq,
            self.pair_i, self.pair_j, low, high, mu, self.tolerance,
            self.max_iterations * (1 + int(continuations)), not warm,
        )  # fmt: skip
        primal = np.empty(layout.num_variables)
        primal[self.x_index[1:]] = X[1:]
        primal[self.u_index] = U
        primal[self.s_index[1:]] = Sl[1:]
        constraint_multipliers = np.empty(layout.num_constraints)
        constraint_multipliers[self.dyn_row] = lam
        constraint_multipliers[self.sep_row[1:]] = -y_c[1:]
        bound_multipliers = np.zeros(layout.num_variables)
        bound_multipliers[self.u_index] = y_hi - y_lo
        bound_multipliers[self.s_index[1:]] = -y_s[1:]
        name = STATUS_NAMES[status]
        return game._Outcome(
            primal=primal,
            constraint_multipliers=constraint_multipliers,
            bound_multipliers=bound_multipliers,
            iterations=int(iterations),
            success=status <= 1,
            return_status=name,
            hit_iteration_cap=name == "Maximum_Iterations_Exceeded",
        )


def build_newton_solvers(config, layout: game.VariableLayout, dt_s: float, bounds: ControlBounds) -> NewtonSolvers:
    """The index maps and weights of the interior point for ``layout`` (no symbolic work: milliseconds)."""
    low, high = np.asarray(bounds.low, dtype=float), np.asarray(bounds.high, dtype=float)
    if np.any(high <= low):
        raise ValueError(f"bounds: the newton game solver needs low < high, got low={bounds.low}, high={bounds.high}")
    n, horizon, pairs = layout.num_agents, layout.horizon_steps, layout.pairs
    num_pairs = len(pairs)
    x_index = np.full((horizon + 1, 3 * n), -1, dtype=np.int64)
    u_index = np.empty((horizon, 2 * n), dtype=np.int64)
    s_index = np.full((horizon + 1, num_pairs), -1, dtype=np.int64)
    dyn_row = np.empty((horizon, 3 * n), dtype=np.int64)
    sep_row = np.full((horizon + 1, num_pairs), -1, dtype=np.int64)
    for i in range(n):
        start = layout.agent_slice(i).start
        for k in range(horizon):
            x_index[k + 1, 3 * i : 3 * i + 3] = start + 3 * k + np.arange(3)
            u_index[k, 2 * i : 2 * i + 2] = start + 3 * horizon + 2 * k + np.arange(2)
            dyn_row[k, 3 * i : 3 * i + 3] = layout.dynamics_rows(i).start + 3 * k + np.arange(3)
    for p in range(num_pairs):
        s_index[1:, p] = np.arange(layout.pair_slack_slice(p).start, layout.pair_slack_slice(p).stop)
        sep_row[1:, p] = np.arange(layout.separation_rows(p).start, layout.separation_rows(p).stop)
    weights = np.array(
        [
            config.goal_weight,
            config.speed_weight,
            config.turn_rate_weight,
            config.acceleration_weight,
            config.turn_acceleration_weight,
            config.slack_penalty,
            config.rotation_reward,
            config.rotation_range_m,
        ]
    )
    return NewtonSolvers(
        layout,
        weights,
        float(dt_s),
        float(config.separation_m**2),
        np.tile(low, n),
        np.tile(high, n),
        x_index,
        u_index,
        s_index,
        dyn_row,
        sep_row,
        np.array([i for i, _ in pairs], dtype=np.int64),
        np.array([j for _, j in pairs], dtype=np.int64),
        *game.reference_bounds(config, layout, bounds),
        config.max_iterations,
        config.tolerance,
    )
