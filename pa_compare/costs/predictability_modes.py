"""How the predictability term is traded against the task: fixed, adaptive or lexicographic (issue 13).

The paper's planner adds ``lambda * sum_k gamma^k KL(q(x_k) || p(x_k))`` with a FIXED lambda and
names two ways out of tuning it (Sec. 6, Future Work): adjust lambda online, "increasingly
prioritizing predictability in safety-critical moments" (Bastarache et al. 2023, Dragan & Srinivasa
2014), or optimise lexicographically, "predictability prioritized subject to a performance
constraint". A ``PredictabilityMode`` selects one of the three per run; it is a planner option, not
a new planner. With ``K_m = sum_k gamma^k KL_k`` the undiscounted-by-lambda predictability cost of
sample ``m`` and ``J_m`` its task cost (every other term):

- ``fixed``: ``J_m + lambda K_m``, the paper's cost; lambda from ``--lambdas``. Bit-identical to
  the planners before this module existed (the planners do not even call it).
- ``adaptive``: ``J_m + lambda_t K_m``, lambda_t chosen at every MPPI iteration by the rule
  ``adaptive_rule``:

  * ``weight_shift`` (default): lambda_t is the smallest lambda at which the predictability term
    moves a share ``rho`` of the importance weight mass, ``TV(w(J + lambda K), w(J)) = rho``, with
    ``w(C)`` the planner's own softmax of costs ``C`` (its temperature rule included) and TV the
    total variation distance; found by bisection on ``log lambda`` in ``[1e-4, 100] * IQR(J) /
    IQR(K)``. When even the upper end moves less than ``rho`` (the KL ranks the samples like the task
    does, so a larger weight costs the task nothing), lambda_t is that upper end (``saturation`` 1,
    the default) or, with ``saturation < 1`` (opt-in), the smallest lambda that already moves
    ``saturation`` of the upper end's shift (``weight_shift_search``). It is scale-free
    (multiply ``J`` and the temperature by c and lambda_t is multiplied by c) and, unlike a ratio of
    spreads, it sees how far the KL *changes the decision*: where K and J are strongly correlated
    (swap-sym) a large lambda changes little, where they disagree (single agent) a small one does.
  * ``spread`` (the rule of before): ``lambda_t = rho * IQR_m(J) / IQR_m(K)``: the KL's spread over
    the step's samples held at a fraction ``rho`` of the task's spread (issue 13's first design;
    ``docs/design.md``, "Predictability modes", why it was replaced).

  Either way lambda_t is then multiplied by ``1 + conflict_gain * closeness``, raised when another
  agent's predicted disc is close to the nominal plan (``closeness`` in [0, 1], 1 inside the
  collision radius), when a surprise costs most (Bastarache et al.'s "legibility matters when
  close", Dragan & Srinivasa's arbitration raised with the stakes). No oracle: J, K and the others'
  predictions are what the agent plans with. ``rho`` is the run's ``lambda`` column.
- ``lexicographic``: the most predictable weighting subject to a performance constraint, by the rule
  ``lexicographic_rule``:

  * ``constrained`` (default): an epsilon-constraint on the importance-weighted task cost over the
    same samples, with the planner's own softmax and temperature rule:
    ``w(lambda) = softmax(-(J + lambda K) / T(J + lambda K))`` and ``lambda*`` the largest lambda in
    ``[0, upper]`` with ``E_{w(lambda)}[J] <= E_{w(0)}[J] + slack * (median J - min J)``: the weighting
    whose expected task cost exceeds task-only MPPI's by at most the slack (``lambda*`` is the
    Lagrange multiplier of that constraint). The plan is ``w(lambda*)``, i.e. a fixed-lambda MPPI step
    at ``lambda*``, so it averages as many samples as one (the rules below average a small feasible
    set: 1 % of the samples at slack 0.2, docs/design.md). Found by bisection on ``log lambda`` over
    the adaptive rule's bracket ``WEIGHT_SHIFT_BRACKET * IQR(J) / IQR(K)``, to
    ``WEIGHT_SHIFT_RESOLUTION``; ``upper`` (the bracket's top) when even it meets the constraint
    (``saturation`` 1, the default) or, with ``saturation < 1`` (opt-in), a third lexicographic level
    there: the smallest lambda whose weighted KL ``E_w[K]`` gets ``saturation`` of the reduction
    ``E_{w(0)}[K] - E_{w(upper)}[K]`` (``constrained_search``); 0 when K has no spread or the
    constraint fails at the bracket's bottom. The slack is relative to
    the task's spread ``median J - min J``, not to ``|E_{w(0)}[J]|``: J carries a part common to
    every sample (the goal distance no sample can remove within the horizon, a family's constant
    terms), which moves ``|E[J]|`` with the distance to the goal and the family's cost offsets, not
    with how much the samples differ; a slack on it would mean something else on every step.
  * ``ess`` (the rule of before): among the samples within the slack of the step's best,
    ``F = {J_m <= min J + slack * (median J - min J)}``, weights ``exp(-(K_m - min_F K) / T_K)`` on
    ``F`` (0 outside), ``T_K`` at which the weights' effective sample size ``ESS = 1 / sum_m w_m^2``
    is ``ess_fraction * |F|`` (bisection; the ESS of a softmax rises monotonically with its
    temperature). ``slack -> 0`` keeps only the best (task-only MPPI's argmin); when the KL does not
    vary on ``F`` the weights are the task cost's MPPI weights on ``F``.
  * ``spread`` (the first rule): as ``ess`` with ``T_K = temperature_fraction * (median_F K - min_F K)``,
    which measured ESS about 1: the plan jumped to one sample per step.

  ``slack`` is the run's ``lambda`` column; the ``constrained`` rule logs ``lambda*`` as the plan's
  ``predictability_lambda``, the other two ``nan``.

- The **conflict floor** (both modes, default on: ``DEFAULT_CONFLICT_HYSTERESIS``; per mode
  ``conflict_hysteresis``; off is the rule of before): at each plan call, if the closeness to another
  agent is > 0 and did not fall since the previous call, every iteration's lambda (lambda_t, lambda*)
  is at least the previous call's last lambda (``conflict_floor``). While the conflict grows the
  rule may raise lambda, never lower it. Measured on swap-sym, the rules alone dropped lambda from
  about 13 to about 1 exactly while the agents closed in; with the floor both modes reach the best
  fixed lambda's planning effort (docs/design.md, "Predictability modes"). No parameter; no other
  agent (the single agent) means closeness 0, so nothing changes there. In the lexicographic mode the
  floor relaxes the slack constraint on the iterations where it binds (lambda above lambda*). The
  MPPI planners (unicycle and road) apply it; the gradient MPC and the convex QP do not (their
  adaptive mode is the rule alone).

One setting for all experiments (no per-task tuning): ``DEFAULT_RHO``, ``DEFAULT_CONFLICT_GAIN``,
``DEFAULT_SLACK``, ``DEFAULT_ESS_FRACTION``, ``DEFAULT_SATURATION``, ``DEFAULT_CONFLICT_HYSTERESIS``
below (and the default rules), the same in the single-agent, swapping and road experiments. ``DEFAULT_SATURATION`` is 1 (the bracket's
top): 0.9 was measured (docs/design.md, "Predictability modes", saturation) and helps the single
agent's and the road's lexicographic mode but not swap-sym, so it stays opt-in.

Everything here is plain numpy over the per-sample arrays, so every sampling planner (unicycle and
road MPPI) calls the same helpers: ``mode_sample_weights``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MODE_KINDS: tuple[str, ...] = ("fixed", "adaptive", "lexicographic")
#: How the adaptive mode picks lambda_t (the first is the default).
ADAPTIVE_RULES: tuple[str, ...] = ("weight_shift", "spread")
#: How the lexicographic mode weights the samples (the first is the default).
LEXICOGRAPHIC_RULES: tuple[str, ...] = ("constrained", "ess", "spread")

#: adaptive (``weight_shift``): the share of the importance weight mass (total variation) the KL moves.
DEFAULT_RHO = 0.3
#: adaptive (``spread``, the rule of before): the KL's spread as a fraction of the task's; its old default.
SPREAD_RULE_RHO = 0.5
#: adaptive (``weight_shift``) and lexicographic (``constrained``): the bisection's bracket on lambda, in
#: units of ``IQR(J) / IQR(K)``. The
#: upper end is lambda_t when the KL cannot move ``rho`` of the mass (it agrees with the task): there
#: the KL's spread is 100 times the task's, beyond which the task terms (collisions) would be noise.
WEIGHT_SHIFT_BRACKET: tuple[float, float] = (1e-4, 100.0)
#: adaptive (``weight_shift``) and lexicographic (``constrained``): the bisection stops when its bracket
#: is this ratio wide (1 %).
WEIGHT_SHIFT_RESOLUTION = 1.01
#: adaptive (``weight_shift``) and lexicographic (``constrained``): where the rule's criterion no longer
#: binds inside the bracket (the KL cannot move ``rho`` of the mass; the constraint holds at the top),
#: lambda is the smallest one that already gets this share of what the bracket's top gets (adaptive:
#: of the top's weight shift; lexicographic: of the attainable reduction of ``E_w[K]``). 1 is the rule
#: of before: the bracket's top itself. Read at call time when a call passes no saturation.
DEFAULT_SATURATION = 1.0
#: adaptive: lambda_t is multiplied by up to 1 + this when another agent is within its collision radius.
DEFAULT_CONFLICT_GAIN = 1.0
#: adaptive and lexicographic ``constrained``: lambda does not fall while the conflict grows (the
#: hysteresis ``conflict_floor``; docs/design.md, "Predictability modes", the conflict floor). False is
#: the rule of before (the rule alone at every iteration). Read at call time when a mode passes ``None``.
DEFAULT_CONFLICT_HYSTERESIS = True
#: lexicographic: relative slack on the task cost (in units of the step's ``median J - min J``), in (0, 1].
DEFAULT_SLACK = 0.2
#: lexicographic (``spread``, the rule of before): the KL temperature as a fraction of its spread on F.
DEFAULT_TEMPERATURE_FRACTION = 0.1
#: lexicographic (``ess``): the weights' effective sample size as a fraction of the feasible set's size.
DEFAULT_ESS_FRACTION = 0.5


@dataclass(frozen=True)
class PredictabilityMode:
    """One way of weighting the predictability term (see the module docstring).

    Attributes:
        kind: ``fixed``, ``adaptive`` or ``lexicographic``.
        rho: adaptive only: the rule's target; ``weight_shift``: the share of the weight mass the KL
            moves, in [0, 1]; ``spread``: the ratio of the KL's spread to the task's (>= 0).
        conflict_gain: adaptive only: how much closeness to another agent raises lambda_t (>= 0).
        slack: lexicographic only: relative slack on the task cost, in (0, 1].
        temperature_fraction: lexicographic ``spread`` rule only: the KL temperature relative to its
            spread (> 0).
        adaptive_rule: ``weight_shift`` (default) or ``spread`` (``ADAPTIVE_RULES``).
        lexicographic_rule: ``constrained`` (default), ``ess`` or ``spread`` (``LEXICOGRAPHIC_RULES``).
        ess_fraction: lexicographic ``ess`` rule only: the target ESS over ``|F|``, in (0, 1).
        saturation: adaptive ``weight_shift`` and lexicographic ``constrained`` rules: the share of the
            bracket's top's effect that suffices where the rule's criterion does not bind, in (0, 1]
            (1: the bracket's top, the rule of before); ``None``: ``DEFAULT_SATURATION`` at call time.
        conflict_hysteresis: adaptive and lexicographic ``constrained``: while the conflict grows
            (another agent's closeness to the plan does not fall between plan calls, and is > 0),
            lambda does not fall below the previous call's (``conflict_floor``); ``False``: the rule
            alone, per iteration (the rule of before); ``None``: ``DEFAULT_CONFLICT_HYSTERESIS`` at
            call time.
    """

    kind: str = "fixed"
    rho: float = DEFAULT_RHO
    conflict_gain: float = DEFAULT_CONFLICT_GAIN
    slack: float = DEFAULT_SLACK
    temperature_fraction: float = DEFAULT_TEMPERATURE_FRACTION
    adaptive_rule: str = ADAPTIVE_RULES[0]
    lexicographic_rule: str = LEXICOGRAPHIC_RULES[0]
    ess_fraction: float = DEFAULT_ESS_FRACTION
    saturation: float | None = None
    conflict_hysteresis: bool | None = None

    def __post_init__(self) -> None:
        check_mode_kind(self.kind)
        if self.adaptive_rule not in ADAPTIVE_RULES:
            raise ValueError(
                f"predictability_adaptive_rule: unknown rule {self.adaptive_rule!r}; valid: {', '.join(ADAPTIVE_RULES)}"
            )
        if self.lexicographic_rule not in LEXICOGRAPHIC_RULES:
            raise ValueError(
                f"predictability_lexicographic_rule: unknown rule {self.lexicographic_rule!r}; "
                f"valid: {', '.join(LEXICOGRAPHIC_RULES)}"
            )
        if not (math.isfinite(self.rho) and self.rho >= 0):
            raise ValueError(f"predictability_rho: must be finite and >= 0, got {self.rho}")
        if self.adaptive_rule == "weight_shift" and self.rho > 1:
            raise ValueError(f"predictability_rho: a share of the weight mass, must be in [0, 1], got {self.rho}")
        if not (math.isfinite(self.ess_fraction) and 0 < self.ess_fraction < 1):
            raise ValueError(f"predictability_ess_fraction: must be in (0, 1), got {self.ess_fraction}")
        if not (math.isfinite(self.conflict_gain) and self.conflict_gain >= 0):
            raise ValueError(f"predictability_conflict_gain: must be finite and >= 0, got {self.conflict_gain}")
        check_slack(self.slack)
        if self.saturation is not None:
            check_saturation(self.saturation)
        if self.conflict_hysteresis is not None and not isinstance(self.conflict_hysteresis, bool):
            raise ValueError(
                f"predictability_conflict_hysteresis: must be True, False or None, got {self.conflict_hysteresis!r}"
            )
        if not (math.isfinite(self.temperature_fraction) and self.temperature_fraction > 0):
            raise ValueError(
                f"predictability_temperature_fraction: must be finite and > 0, got {self.temperature_fraction}"
            )

    @property
    def is_fixed(self) -> bool:
        return self.kind == "fixed"

    @property
    def uses_conflict_floor(self) -> bool:
        """Whether this mode's lambda is held by ``conflict_floor`` (its own setting, else the
        module's ``DEFAULT_CONFLICT_HYSTERESIS``, read now); never for ``fixed`` and the
        lexicographic ``ess`` / ``spread`` rules, which have no lambda to hold."""
        if self.is_fixed or (self.kind == "lexicographic" and self.lexicographic_rule != "constrained"):
            return False
        return bool(DEFAULT_CONFLICT_HYSTERESIS if self.conflict_hysteresis is None else self.conflict_hysteresis)

    @property
    def parameter(self) -> float:
        """What a run of this mode carries in its ``lambda`` column: rho, the slack, or 0 for fixed."""
        return {"adaptive": self.rho, "lexicographic": self.slack}.get(self.kind, 0.0)

    @classmethod
    def for_run(cls, kind: str, parameter: float) -> PredictabilityMode:
        """The mode of a sweep run: ``parameter`` is the run's ``lambda`` column (lambda, rho or slack)."""
        check_mode_kind(kind)
        if kind == "adaptive":
            return cls(kind, rho=float(parameter))
        if kind == "lexicographic":
            return cls(kind, slack=float(parameter))
        return cls(kind)


def check_saturation(saturation: float) -> float:
    """``saturation`` if it is in (0, 1], else a ``ValueError`` naming the setting."""
    if not (math.isfinite(saturation) and 0 < saturation <= 1):
        raise ValueError(f"predictability_saturation: must be in (0, 1], got {saturation}")
    return float(saturation)


def _saturation(saturation: float | None) -> float:
    """The saturation a call uses: its own, else the module's ``DEFAULT_SATURATION`` (read now)."""
    return check_saturation(DEFAULT_SATURATION if saturation is None else saturation)


def check_mode_kind(kind: str) -> str:
    if kind not in MODE_KINDS:
        raise ValueError(f"predictability: unknown mode {kind!r}; valid: {', '.join(MODE_KINDS)}")
    return kind


def check_slack(slack: float) -> float:
    if not (math.isfinite(slack) and 0 < slack <= 1):
        raise ValueError(f"predictability_slack: must be in (0, 1], got {slack}")
    return slack


FIXED = PredictabilityMode()


def mode_parameter(kind: str, rho: float | None = None, slack: float | None = None) -> float | None:
    """The one number a non-fixed mode's runs carry in the ``lambda`` column (None for fixed)."""
    if kind == "adaptive":
        return DEFAULT_RHO if rho is None else float(rho)
    if kind == "lexicographic":
        return DEFAULT_SLACK if slack is None else check_slack(float(slack))
    return None


def robust_spread(values: np.ndarray) -> float:
    """The interquartile range of the finite ``values``, or their ``median - min`` if that is 0
    (most samples tie, e.g. clipped at a bound), or 0."""
    finite = values[np.isfinite(values)]
    if finite.size < 2:
        return 0.0
    low, median, high = np.percentile(finite, (25.0, 50.0, 75.0))
    spread = float(high - low)
    if spread > 0:
        return spread
    return float(median - finite.min())


def conflict_closeness(positions: np.ndarray, centres: np.ndarray | None, radii: np.ndarray | None) -> float:
    """How close the nominal plan comes to another agent's predicted disc, in [0, 1].

    ``max_o r_o / max(min_k ||p_k - c_{k,o}||, r_o)``: 1 when the plan enters a disc, ``r / d`` at
    distance ``d``, 0 without other agents. ``positions`` ``(H, 2)``, ``centres`` ``(H, O, 2)``, ``radii`` ``(O,)``.
    """
    if centres is None or radii is None or radii.size == 0:
        return 0.0
    horizon = min(positions.shape[0], centres.shape[0])
    distances = np.linalg.norm(positions[:horizon, None, :] - centres[:horizon], axis=-1).min(axis=0)
    return float(np.max(radii / np.maximum(distances, np.maximum(radii, 1e-9))))


def conflict_floor(
    mode: PredictabilityMode, closeness: float, previous_closeness: float | None, previous_lambda: float
) -> float:
    """The lower bound on lambda for one plan call (the conflict hysteresis): ``previous_lambda``, the
    lambda the previous plan call ended with, while the conflict grows (``closeness > 0`` and
    ``closeness >= previous_closeness``, both ``conflict_closeness`` of consecutive plan calls), else 0.

    Why: the paper's hint is to raise lambda "in safety-critical moments"; measured on swap-sym
    (docs/design.md, "Predictability modes"), the per-iteration rules do the opposite: while the two
    agents close in (9 m -> 4 m) the KL and the task disagree over the samples, TV reaches rho (the
    constraint binds) and lambda falls from the bracket's top (about 13) to 0.003-0.03 of it for ~14
    consecutive steps. With the floor the rule can raise lambda as the conflict grows but not lower it
    until the other agent's predicted disc starts moving away from the plan; then the rule alone
    applies again. No parameter; without other agents (closeness 0) the floor is 0, so the single
    agent is unchanged, and the first call of an episode (``previous_closeness`` None) has none.
    0 too when ``mode.uses_conflict_floor`` is False or ``previous_lambda`` is not finite."""
    if not mode.uses_conflict_floor or previous_closeness is None or not math.isfinite(previous_lambda):
        return 0.0
    if closeness > 0.0 and closeness >= previous_closeness:
        return max(float(previous_lambda), 0.0)
    return 0.0


def effective_sample_size(weights: np.ndarray) -> float:
    """``1 / sum_m w_m^2`` of normalised ``(M,)`` weights (0 if every weight is 0): how many samples
    the weighted mean effectively averages (M for uniform weights, 1 for one sample)."""
    squares = float(np.dot(weights, weights))
    return 1.0 / squares if squares > 0 else 0.0


def spread_lambda(rho: float, task_costs: np.ndarray, kl_costs: np.ndarray) -> float:
    """``rho * IQR(J) / IQR(K)`` (``robust_spread``), 0 if K has no spread: the ``spread`` rule."""
    kl_spread = robust_spread(kl_costs)
    if kl_spread <= 0:
        return 0.0
    return rho * robust_spread(task_costs) / kl_spread


def weight_shift(
    task_costs: np.ndarray, kl_costs: np.ndarray, weight: float, temperature_of: Callable[[np.ndarray], float]
) -> float:
    """``TV(w(J + weight K), w(J))`` in [0, 1]: the share of the importance mass the KL moves at
    ``weight``; ``w(C) = softmax_weights(C, temperature_of(C))`` (finite samples of both only)."""
    finite = np.isfinite(task_costs) & np.isfinite(kl_costs)
    task, kl = task_costs[finite], kl_costs[finite]
    return _shift(task, kl, softmax_weights(task, temperature_of(task)), weight, temperature_of)


def _shift(task: np.ndarray, kl: np.ndarray, base: np.ndarray, weight: float, temperature_of) -> float:
    """``weight_shift`` on finite ``task`` and ``kl`` with the task's weights ``base`` computed once."""
    combined = task + weight * kl
    return 0.5 * float(np.abs(softmax_weights(combined, temperature_of(combined)) - base).sum())


def weight_shift_lambda(
    rho: float,
    task_costs: np.ndarray,
    kl_costs: np.ndarray,
    temperature_of: Callable[[np.ndarray], float],
    saturation: float | None = None,
) -> float:
    """The ``weight_shift`` rule's lambda: ``weight_shift_search(...)[0]``."""
    return weight_shift_search(rho, task_costs, kl_costs, temperature_of, saturation)[0]


def weight_shift_search(
    rho: float,
    task_costs: np.ndarray,
    kl_costs: np.ndarray,
    temperature_of: Callable[[np.ndarray], float],
    saturation: float | None = None,
) -> tuple[float, str]:
    """The ``weight_shift`` rule: the smallest lambda (to ``WEIGHT_SHIFT_RESOLUTION``) with
    ``weight_shift(J, K, lambda) >= rho``, by bisection on ``log lambda`` over
    ``WEIGHT_SHIFT_BRACKET * IQR(J) / IQR(K)``; 0 if K has no spread or ``rho`` is 0.
    ``temperature_of`` maps ``(M,)`` costs to the planner's softmax temperature for them (absolute,
    or relative to their spread). Returns the lambda and which branch gave it: ``crossing`` (the
    shift crosses ``rho`` inside the bracket), ``bottom`` (the bracket's lower end already moves
    ``rho``), ``zero``, ``top`` or ``saturated``.

    If even the bracket's upper end moves less than ``rho`` (the KL ranks the samples as the task
    does; more weight buys no more shift), the target becomes ``saturation * shift(top)``: the
    smallest lambda that already moves that share of what the top moves (branch ``saturated``; the
    bracket's lower end if it already does). At ``saturation`` 1 (``None``: ``DEFAULT_SATURATION``)
    it is the upper end itself (branch ``top``, the rule of before). The result outside this branch
    does not depend on ``saturation``.

    Bisection assumes the shift grows with lambda (it does for the measured steps; where it does
    not, the result is still a lambda at which the shift crosses its target)."""
    saturation = _saturation(saturation)
    finite = np.isfinite(task_costs) & np.isfinite(kl_costs)
    kl_spread = robust_spread(kl_costs[finite])
    if kl_spread <= 0 or rho <= 0:
        return 0.0, "zero"
    task_spread = robust_spread(task_costs[finite])
    # The bracket's unit: the spread ratio, or (a task cost without spread) temperature over K's spread.
    unit = (task_spread if task_spread > 0 else temperature_of(task_costs[finite])) / kl_spread
    low, high = WEIGHT_SHIFT_BRACKET[0] * unit, WEIGHT_SHIFT_BRACKET[1] * unit
    task, kl = task_costs[finite], kl_costs[finite]
    base = softmax_weights(task, temperature_of(task))

    def shift(weight: float) -> float:
        return _shift(task, kl, base, weight, temperature_of)

    target, branch = rho, "crossing"
    at_top = shift(high)
    if at_top < rho:
        if saturation >= 1.0:
            return high, "top"
        target, branch = saturation * at_top, "saturated"
    if shift(low) >= target:
        return low, ("bottom" if branch == "crossing" else branch)
    return _smallest_reaching(shift, target, low, high), branch


def _smallest_reaching(function: Callable[[float], float], target: float, low: float, high: float) -> float:
    """Bisection on ``log lambda`` to ``WEIGHT_SHIFT_RESOLUTION`` for ``function(lambda) >= target``,
    given ``function(low) < target <= function(high)``: the upper end of the final bracket."""
    while high / low > WEIGHT_SHIFT_RESOLUTION:  # invariant: function(low) < target <= function(high)
        middle = math.sqrt(low * high)
        if function(middle) >= target:
            high = middle
        else:
            low = middle
    return high


def adaptive_lambda(
    mode: PredictabilityMode,
    task_costs: np.ndarray,
    kl_costs: np.ndarray,
    closeness: float,
    temperature_of: Callable[[np.ndarray], float] | None = None,
    floor: float = 0.0,
) -> float:
    """lambda_t of the adaptive ``mode`` over one set of samples: its rule's lambda (``weight_shift_lambda``
    or ``spread_lambda``) times ``1 + conflict_gain * closeness``, at least ``floor`` (``conflict_floor``;
    0: the rule alone). ``task_costs`` and ``kl_costs`` ``(M,)``; ``temperature_of`` (``weight_shift``
    only, required there): the softmax temperature of ``(M,)`` costs."""
    if mode.adaptive_rule == "spread":
        base = spread_lambda(mode.rho, task_costs, kl_costs)
    else:
        if temperature_of is None:
            raise ValueError("adaptive_lambda: the weight_shift rule needs the planner's temperature_of")
        base = weight_shift_lambda(mode.rho, task_costs, kl_costs, temperature_of, mode.saturation)
    weight = base * (1.0 + mode.conflict_gain * closeness)
    return max(weight, floor) if floor > 0.0 else weight


def _expected_task(task: np.ndarray, kl: np.ndarray, weight: float, temperature_of, offset: float) -> float:
    """``E_{w(weight)}[J] - offset`` on finite ``task`` and ``kl``, ``w`` the softmax of ``J + weight K``
    at its own temperature (``weight`` 0: of ``J`` alone, as the planner weights task-only MPPI)."""
    combined = task + weight * kl if weight > 0 else task
    return float(np.dot(softmax_weights(combined, temperature_of(combined)), task - offset))


def _expected_kl(task: np.ndarray, kl: np.ndarray, weight: float, temperature_of, offset: float) -> float:
    """``E_{w(weight)}[K] - offset``, ``w`` as in ``_expected_task``."""
    combined = task + weight * kl if weight > 0 else task
    return float(np.dot(softmax_weights(combined, temperature_of(combined)), kl - offset))


def constrained_lambda(
    slack: float,
    task_costs: np.ndarray,
    kl_costs: np.ndarray,
    temperature_of: Callable[[np.ndarray], float],
    saturation: float | None = None,
) -> float:
    """The lexicographic ``constrained`` rule's lambda*: ``constrained_search(...)[0]``."""
    return constrained_search(slack, task_costs, kl_costs, temperature_of, saturation)[0]


def constrained_search(
    slack: float,
    task_costs: np.ndarray,
    kl_costs: np.ndarray,
    temperature_of: Callable[[np.ndarray], float],
    saturation: float | None = None,
) -> tuple[float, str]:
    """The lexicographic ``constrained`` rule: the largest lambda (to ``WEIGHT_SHIFT_RESOLUTION``) with
    ``E_{w(lambda)}[J] <= E_{w(0)}[J] + slack * (median J - min J)``, ``w(lambda)`` the softmax of
    ``J + lambda K`` at ``temperature_of(J + lambda K)`` (the planner's temperature rule), by
    bisection on ``log lambda`` over ``WEIGHT_SHIFT_BRACKET * IQR(J) / IQR(K)`` (as
    ``weight_shift_lambda``); 0 if K has no spread or the constraint fails at the bracket's lower
    end. ``task_costs`` and ``kl_costs`` ``(M,)``; finite samples of both only. Returns lambda* and
    its branch: ``crossing`` (the constraint binds inside the bracket), ``zero``, ``top`` or
    ``saturated``.

    If even the bracket's upper end meets the constraint, the constraint does not choose; the next
    lexicographic level is the predictability objective itself, the weighted KL ``E_w(lambda)[K]``:
    lambda* is the smallest lambda whose ``E_w[K]`` is within ``1 - saturation`` of the whole
    attainable reduction, ``E_w[K] <= E_top[K] + (1 - saturation) (E_0[K] - E_top[K])`` (``E_0`` of
    task-only MPPI's weights, ``E_top`` at the bracket's top): among the (nearly) most predictable
    weightings, the one that moves task-only MPPI's least (branch ``saturated``; the bracket's lower
    end if it already meets it, and the top if the lambda found breaks the task constraint, which a
    non-monotone ``E_w[J]`` allows). At ``saturation`` 1 (``None``: ``DEFAULT_SATURATION``) lambda*
    is the top (branch ``top``, the rule of before). Outside this branch the result does not depend
    on ``saturation``.

    ``E_w[J]`` and ``E_w[K]`` need not be monotone in lambda (the weights move toward the low-K
    samples, whose task cost need not rise steadily; a spread-relative temperature rescales with
    lambda). The bisection then returns a crossing: a lambda that meets its condition with one at
    most ``WEIGHT_SHIFT_RESOLUTION`` times larger (constraint) or smaller (KL target) that does not,
    not necessarily the extreme such lambda. On a monotone function it is the extreme one.
    """
    saturation = _saturation(saturation)
    finite = np.isfinite(task_costs) & np.isfinite(kl_costs)
    task, kl = task_costs[finite], kl_costs[finite]
    kl_spread = robust_spread(kl)
    if kl_spread <= 0:
        return 0.0, "zero"
    task_spread = robust_spread(task)
    # The bracket's unit: the spread ratio, or (a task cost without spread) temperature over K's spread.
    unit = (task_spread if task_spread > 0 else temperature_of(task)) / kl_spread
    low, high = WEIGHT_SHIFT_BRACKET[0] * unit, WEIGHT_SHIFT_BRACKET[1] * unit
    # Expectations relative to min J (min K): the constant offsets cancel before the sums (rounding).
    best = float(task.min())
    budget = _expected_task(task, kl, 0.0, temperature_of, best) + slack * (float(np.median(task)) - best)
    if _expected_task(task, kl, high, temperature_of, best) <= budget:
        if saturation >= 1.0:
            return high, "top"
        return _saturated_kl_lambda(task, kl, temperature_of, saturation, low, high, best, budget), "saturated"
    if _expected_task(task, kl, low, temperature_of, best) > budget:
        return 0.0, "zero"
    while high / low > WEIGHT_SHIFT_RESOLUTION:  # invariant: E(low) <= budget < E(high)
        middle = math.sqrt(low * high)
        if _expected_task(task, kl, middle, temperature_of, best) <= budget:
            low = middle
        else:
            high = middle
    return low, "crossing"


def _saturated_kl_lambda(task, kl, temperature_of, saturation: float, low: float, high: float, best: float, budget):
    """``constrained_search``'s ``saturated`` branch on finite ``task`` and ``kl`` (the constraint
    holds at ``high``): the smallest lambda in ``[low, high]`` with ``E_w[K]`` within ``1 - saturation``
    of the reduction ``E_0[K] - E_high[K]``, or ``high`` if that lambda breaks the constraint."""
    floor = float(kl.min())
    at_zero = _expected_kl(task, kl, 0.0, temperature_of, floor)
    at_top = _expected_kl(task, kl, high, temperature_of, floor)
    # The target as "reduction achieved >= saturation * attainable": the negated E_w[K] must reach it.
    target = -(at_top + (1.0 - saturation) * max(at_zero - at_top, 0.0))

    def reduction(weight: float) -> float:
        return -_expected_kl(task, kl, weight, temperature_of, floor)

    if reduction(low) >= target:
        found = low
    else:
        found = _smallest_reaching(reduction, target, low, high)
    if found < high and _expected_task(task, kl, found, temperature_of, best) > budget:
        return high  # the task constraint comes first (lexicographic): the top meets it
    return found


def lexicographic_feasible(task_costs: np.ndarray, slack: float) -> np.ndarray:
    """``(M,)`` bool: finite samples with ``J <= min J + slack * (median J - min J)`` (the best always is)."""
    finite = np.isfinite(task_costs)
    if not finite.any():
        return finite
    best = float(task_costs[finite].min())
    median = float(np.median(task_costs[finite]))
    return finite & (task_costs <= best + slack * (median - best))


def ess_temperature(excess: np.ndarray, fraction: float) -> float:
    """The temperature ``T`` at which ``w = softmax(-excess / T)`` has ``effective_sample_size(w) =
    fraction * n`` (``excess`` ``(n,)`` finite, >= 0, min 0, not all 0), by bisection on ``log T``.

    The ESS of a softmax grows monotonically with its temperature, from the number of zeros of
    ``excess`` (T -> 0) to ``n`` (T -> inf); if the zeros alone reach the target the smallest
    bracketed temperature is returned (the weights are then uniform on the zeros, to rounding).
    """
    count = excess.size
    target = fraction * count
    scale = float(excess.max())
    low, high = 1e-6 * scale, 1e6 * scale

    def ess_at(temperature: float) -> float:
        values = np.exp(-excess / temperature)
        return float(values.sum() ** 2 / np.dot(values, values))

    if ess_at(low) >= target:
        return low
    # 1e6 times the range: every weight is within 1e-6 of the others, ESS ~ n > target (fraction < 1).
    for _ in range(200):  # ~45 halvings of the 12 decades reach the float resolution; 200 is a guard
        middle = math.sqrt(low * high)
        if ess_at(middle) >= target:
            high = middle
        else:
            low = middle
        if high / low <= 1.0 + 1e-12:
            break
    return high


def lexicographic_weights(
    mode: PredictabilityMode, task_costs: np.ndarray, kl_costs: np.ndarray, task_temperature: float
) -> np.ndarray:
    """Normalised ``(M,)`` importance weights of the lexicographic ``ess`` and ``spread`` rules (all 0
    if no cost is finite): the KL softmax on the feasible set, its temperature by
    ``mode.lexicographic_rule``. The ``constrained`` rule is a softmax at ``constrained_lambda``
    (``mode_sample_weights``)."""
    if mode.lexicographic_rule == "constrained":
        raise ValueError("lexicographic_weights: the constrained rule weights by constrained_lambda")
    feasible = lexicographic_feasible(task_costs, mode.slack) & np.isfinite(kl_costs)
    weights = np.zeros(task_costs.shape[0])
    if not feasible.any():
        return weights
    kl = kl_costs[feasible]
    excess = kl - float(kl.min())
    if mode.lexicographic_rule == "spread":
        spread = float(np.median(kl) - kl.min())
        temperature = mode.temperature_fraction * spread
    else:
        spread = float(excess.max())
        temperature = ess_temperature(excess, mode.ess_fraction) if spread > 0 else 0.0
    if spread > 0:
        exponent = -excess / temperature
    else:  # the KL does not rank the feasible samples: rank them by the task cost
        task = task_costs[feasible]
        exponent = -(task - task.min()) / task_temperature
    values = np.exp(exponent)
    weights[feasible] = values / values.sum()
    return weights


def mode_sample_weights(
    mode: PredictabilityMode,
    task_costs: np.ndarray,
    kl_costs: np.ndarray,
    temperature: float | Callable[[np.ndarray], float],
    closeness: float = 0.0,
    floor: float = 0.0,
) -> tuple[np.ndarray, float]:
    """The importance weights of one sampling iteration under a non-fixed ``mode``, and the lambda used.

    For a planner whose kernel returns the task cost ``J`` ``(M,)`` and the predictability cost
    ``K`` ``(M,)`` (``sum_k gamma^k KL_k``, lambda = 1) separately. ``temperature`` is the MPPI
    softmax temperature, a number or a function of the ``(M,)`` costs it weights (a temperature
    relative to their spread). Returns normalised weights (all zero when no sample is finite) and
    the lambda used: lambda_t (adaptive), lambda* (lexicographic ``constrained``; the weights are then
    the softmax of ``J + lambda* K``, of ``J`` alone at lambda* = 0), ``nan`` (lexicographic ``ess`` and
    ``spread``, which weight no sum of the two). ``floor``: the ``conflict_floor`` of this plan call
    (adaptive and ``constrained``: lambda is at least it; 0: the rule alone).
    """
    temperature_of = temperature if callable(temperature) else (lambda _costs: float(temperature))
    if mode.kind == "adaptive":
        weight = adaptive_lambda(mode, task_costs, kl_costs, closeness, temperature_of, floor)
        costs = task_costs + weight * kl_costs if weight > 0 else task_costs
        return softmax_weights(costs, temperature_of(costs)), weight
    if mode.kind == "lexicographic" and mode.lexicographic_rule == "constrained":
        weight = constrained_lambda(mode.slack, task_costs, kl_costs, temperature_of, mode.saturation)
        weight = max(weight, floor) if floor > 0.0 else weight
        costs = task_costs + weight * kl_costs if weight > 0 else task_costs
        return softmax_weights(costs, temperature_of(costs)), weight
    if mode.kind == "lexicographic":
        return lexicographic_weights(mode, task_costs, kl_costs, temperature_of(task_costs)), float("nan")
    raise ValueError("mode_sample_weights: the fixed mode is the planner's own weighting")


def softmax_weights(costs: np.ndarray, temperature: float) -> np.ndarray:
    """``exp(-(J - min J) / T)`` normalised, 0 for non-finite costs (all 0 if none is finite)."""
    finite = np.isfinite(costs)
    weights = np.zeros(costs.shape[0])
    if not finite.any():
        return weights
    shifted = costs[finite] - costs[finite].min()
    values = np.exp(-shifted / temperature)
    weights[finite] = values / values.sum()
    return weights


def gaussian_kl_2d(mean_q: np.ndarray, cov_q: np.ndarray, mean_p: np.ndarray, cov_p: np.ndarray) -> np.ndarray:
    """``KL(N(mean_q, cov_q) || N(mean_p, cov_p))`` of 2-D Gaussians, broadcast over leading axes."""
    precision = np.linalg.inv(cov_p)
    diff = mean_p - mean_q
    trace = np.einsum("...ij,...ji->...", precision, cov_q)
    quadratic = np.einsum("...i,...ij,...j->...", diff, precision, diff)
    log_det = np.log(np.linalg.det(cov_p)) - np.log(np.linalg.det(cov_q))
    return 0.5 * (trace - 2.0 + quadratic + log_det)


#: The planned-position covariance of the ``mean_prediction_kl`` metric: ``(0.1 m)^2 I``, the
#: planners' ``planned_position_std_m`` in every family, fixed so the metric compares planners.
METRIC_PLANNED_STD_M = 0.1


def mixture_prediction_kl(
    positions: np.ndarray, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray
) -> np.ndarray:
    """Per step, ``KL(N(x, (0.1 m)^2 I) || sum_g w_g N(mu_g, S_g))`` by the variational surrogate
    (``-log sum_g w_g exp(-KL_g)``; exact for one mode). ``positions`` ``(T, 2)``, ``weights``
    ``(T, G)``, ``means`` ``(T, G, 2)``, ``covariances`` ``(T, G, 2, 2)`` -> ``(T,)``."""
    cov_q = METRIC_PLANNED_STD_M**2 * np.eye(2)
    mode_kls = gaussian_kl_2d(positions[:, None, :], cov_q, means, covariances)  # (T, G)
    smallest = np.min(np.where(weights > 0, mode_kls, np.inf), axis=1)
    total = np.sum(np.where(weights > 0, weights * np.exp(smallest[:, None] - mode_kls), 0.0), axis=1)
    return smallest - np.log(total)


#: The probe cloud of the gradient planners' non-fixed modes (they sample nothing of their own): its
#: size, the perturbation covariance on ``[v, omega]`` (the unicycle MPPI's default noise) and the
#: seed of its generator (each planner restarts it in ``reset``).
PROBE_SAMPLES = 64
PROBE_COVARIANCE = ((0.3, 0.0), (0.0, 0.3))
PROBE_SEED = 0


def probe_cloud_costs(problem, controls: np.ndarray, cost, bounds, dt_s: float, rng: np.random.Generator):
    """``(J, K)`` ``(PROBE_SAMPLES,)`` over a cloud around ``controls`` ``(H, 2)``: ``controls`` itself
    (sample 0) and ``PROBE_SAMPLES - 1`` perturbations ``N(0, PROBE_COVARIANCE)`` drawn from ``rng``,
    clipped into ``bounds``, rolled out with the unicycle and costed by the numpy evaluator with
    ``cost`` (a ``CostConfig`` with the KL at lambda = 1): ``J`` every term but the KL, ``K`` the KL."""
    # Imported here: the CLI imports this module, and the rollouts load numba.
    from pa_compare.compiled.rollouts import unicycle_rollout
    from pa_compare.costs.unicycle import evaluate_cost_terms

    noise = rng.multivariate_normal(np.zeros(2), np.asarray(PROBE_COVARIANCE), (PROBE_SAMPLES - 1, controls.shape[0]))
    cloud = np.concatenate((controls[None], bounds.clip(controls[None] + noise)))
    states = unicycle_rollout(problem.state, cloud, dt_s)
    terms = evaluate_cost_terms(states, cloud, problem, cost)
    kl = np.asarray(terms.pop("predictability"), dtype=float)
    return np.sum([np.asarray(value, dtype=float) for value in terms.values()], axis=0), kl


def mode_planner_options(options: dict, kind: str, parameter: float) -> dict:
    """A planner's options for a run of mode ``kind``: unchanged for fixed (the code path of before
    issue 13), plus ``predictability=PredictabilityMode`` otherwise (a planner that has no such
    option refuses it: the mode is not supported there)."""
    if kind == "fixed":
        return options
    return {**options, "predictability": PredictabilityMode.for_run(kind, parameter)}


def mode_cost_weight(kind: str, parameter: float) -> float:
    """The cost's ``predictability_weight`` for a run: lambda for fixed; 1 otherwise (the term is on;
    the mode, not the weight, sets how much it counts)."""
    return float(parameter) if kind == "fixed" else 1.0


def planner_lambda(planner: object) -> float:
    """The predictability weight ``planner`` used in its last plan (for the episode logs): its
    ``predictability_lambda`` if it has one (the MPPI planners: lambda_t in the adaptive mode, lambda*
    in the lexicographic ``constrained`` rule, nan in its other rules), else its cost's fixed
    ``predictability_weight``, else nan."""
    value = getattr(planner, "predictability_lambda", None)
    if value is None:
        value = getattr(getattr(planner, "cost", None), "predictability_weight", float("nan"))
    return float(value)
