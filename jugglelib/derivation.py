r"""The derivation of eREPS checked by computation: the paper's printed expressions next to the corrected ones.

Notebook ``02_ereps_derivation`` derives the learner of [ploeger2020, Sec. 4.2 and App. A] and checks every
step with the functions here. The duals, the Lagrangian, the KL terms, the mixture moments and the generic
minimisers are written independently of :mod:`jugglelib.ereps` (plain numpy: ``solve`` and ``slogdet``
instead of its Cholesky factors and whitened coordinates), so agreement between the two is evidence for
both. :func:`printed_xi_objective` and :func:`printed_xi_argmax` call :func:`jugglelib.ereps.constrained_fit`
and :func:`update_kls` calls :func:`jugglelib.ereps.update` on purpose: they evaluate the paper's printed
objective at the code's closed form, and measure the code's update. Nothing in the learning path imports
this module.

Notation (the paper's, with the code's names in brackets): old policy :math:`\pi_k = \mathcal N(\mu_k,
\Sigma_k)` (``mean_k``, ``cov_k``), ``n`` parameters, ``N`` rollouts :math:`\theta_i` (``thetas``, (N, n))
with returns :math:`R_i` (``returns``), sample weights :math:`w_i` (``weights``, sum 1), KL bound
:math:`\epsilon` (``epsilon``, nats), multipliers :math:`\eta` (return units) and :math:`\xi`
(dimensionless).

* Step 1, the sample-based eta dual written apart from :mod:`jugglelib.ereps` (with or without its
  :math:`1/N`) and minimised by a generic scalar minimiser instead of a root finder:
  :func:`sample_eta_dual`, :func:`generic_eta_minimum`; the paper's printed eta dual with the density
  factor: :func:`printed_eta_dual`, :func:`printed_eta_dual_derivative`, :func:`printed_eta_minimiser`.
* Step 2, the M-step Lagrangian with any signs of the four KL terms: :class:`KLTerms`,
  :func:`kl_terms`, :func:`mstep_lagrangian`, :data:`CORRECT_SIGNS`, :data:`PRINTED_SIGNS`; the paper's
  printed xi objective :func:`printed_xi_objective`, its argmax :func:`printed_xi_argmax`, and its
  gradient lines :func:`paper_gradients`; the xi dual minimised by a generic scalar minimiser
  :func:`generic_xi_minimum`; which of the 16 sign choices give :math:`2(\epsilon - \mathrm{KL})`
  :func:`matching_signs`, :data:`SIGN_TERMS`, :func:`printed_sign_errors`; the gradient lines and the
  closed form checked by central differences :func:`gradient_line_errors`, :func:`closed_form_residuals`;
  central differences :func:`numerical_gradient`, :func:`lagrangian_gradients`; the mixture reading of the closed form
  :func:`mixture_moments`.
* The continuous problem for a quadratic return, solved in closed form: :func:`quadratic_limit` (what the
  sample-based eREPS tends to as N grows), with plain eREPS measured against it for growing N
  :func:`plain_limit_study` (:class:`PlainLimitStudy`); for any return in one dimension, by quadrature, with the
  Gaussian fit it tends to (its moment projection): :func:`moment_projection`.
* Random test problems and the ablation of notebook 02: :func:`random_gaussian`, :func:`random_problem`,
  :func:`ablation_returns`, :func:`update_kls`; the closed-form M-step against SLSQP on random problems
  :func:`closed_form_vs_slsqp` (:class:`SlsqpComparison`); how far an update moves: :func:`step_size`; 2-D pictures:
  :func:`ellipse`.
* The studies behind notebook 02's longest cells, each returning the numbers its checks test: the eta dual
  of one set of returns against generic solvers :func:`eta_dual_study` (:class:`EtaDualStudy`); the xi dual
  :func:`xi_dual_study` (:class:`XiDualStudy`); where the printed xi objective peaks
  :func:`printed_xi_landing`, :func:`printed_xi_case` (:class:`PrintedXiLanding`, :class:`PrintedXiCase`,
  grid :data:`PRINTED_XI_GRID`); the printed eta dual in other units of the parameters
  :func:`log_density_in_unit`, :func:`printed_eta_units` (:class:`PrintedEtaUnits`). They call
  :mod:`jugglelib.ereps` on purpose: they measure the code's solutions.
* The spline coefficients as printed [ploeger2020, Sec. 4.1]: :func:`printed_hermite_coefficients`
  (notebook 01 shows them against :mod:`jugglelib.spline`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import optimize, special, stats

from jugglelib import ereps, ereps_generic

__all__ = [
    "CORRECT_SIGNS",
    "EtaDualStudy",
    "PRINTED_SIGNS",
    "PRINTED_XI_GRID",
    "PlainLimitStudy",
    "PrintedEtaUnits",
    "RETURN_KINDS",
    "SlsqpComparison",
    "SIGN_TERMS",
    "KLTerms",
    "MomentProjection",
    "PrintedXiCase",
    "PrintedXiLanding",
    "QuadraticLimit",
    "XiDualStudy",
    "ablation_returns",
    "closed_form_residuals",
    "closed_form_vs_slsqp",
    "ellipse",
    "eta_dual_study",
    "generic_eta_minimum",
    "generic_xi_minimum",
    "gradient_line_errors",
    "kl_terms",
    "lagrangian_gradients",
    "log_density_in_unit",
    "matching_signs",
    "mixture_moments",
    "moment_projection",
    "mstep_lagrangian",
    "numerical_gradient",
    "paper_gradients",
    "plain_limit_study",
    "printed_eta_dual",
    "printed_eta_dual_derivative",
    "printed_eta_minimiser",
    "printed_eta_units",
    "printed_hermite_coefficients",
    "printed_sign_errors",
    "printed_xi_case",
    "printed_xi_landing",
    "printed_xi_argmax",
    "printed_xi_objective",
    "quadratic_eta_dual",
    "quadratic_limit",
    "random_gaussian",
    "random_problem",
    "sample_eta_dual",
    "step_size",
    "update_kls",
    "weighted_log_likelihood",
    "xi_dual_study",
]

# log(eta) beyond which printed_eta_minimiser reports the limit 0 or inf (exp() stays in the float range)
_LOG_ETA_RANGE = (-690.0, 600.0)

# ---------------------------------------------------------------------------------------------------
# Step 1: the sample-based eta dual, written apart from jugglelib.ereps, and a generic minimiser
# ---------------------------------------------------------------------------------------------------


def sample_eta_dual(eta: float, returns, epsilon: float, average: bool = True) -> float:
    r"""The sample-based eta dual :math:`g(\eta) = \eta\epsilon + \eta\log\big(\frac1N\sum_{i=1}^N
    e^{R_i/\eta}\big)` (return units; ``eta`` > 0 in return units, ``epsilon`` in nats), by
    ``scipy.special.logsumexp``, independently of :func:`jugglelib.ereps.eta_dual`.

    ``average=False`` drops the :math:`1/N`: :math:`\eta\epsilon + \eta\log\sum_i e^{R_i/\eta}`
    (the printed dual without its density factor), which is :math:`g(\eta) + \eta\log N`.
    """
    returns = np.asarray(returns, dtype=float)
    log_sum = float(special.logsumexp(returns / eta))
    return eta * epsilon + eta * (log_sum - (math.log(returns.shape[0]) if average else 0.0))


def generic_eta_minimum(
    returns, epsilon: float, average: bool = True, log_eta_range: tuple[float, float] = (-12.0, 6.0)
) -> tuple[float, float]:
    r"""Minimise :func:`sample_eta_dual` over :math:`\eta` with a generic bounded scalar minimiser
    (``scipy.optimize.minimize_scalar``, method ``bounded``, on :math:`\log(\eta/\Delta R)` in
    ``log_eta_range``, :math:`\Delta R` the returns' range): no derivative, no root finder, nothing
    from :mod:`jugglelib.ereps`. Returns ``(eta, g(eta))`` (return units). A minimiser that sits at the
    lower end of the range means the dual decreases towards :math:`\eta \to 0` (no minimiser over
    :math:`\eta > 0`; the infimum is the limit :math:`\max_i R_i`).
    """
    returns = np.asarray(returns, dtype=float)
    scale = float(np.ptp(returns))

    def dual(log_eta: float) -> float:
        return sample_eta_dual(scale * math.exp(log_eta), returns, epsilon, average) / scale

    result = optimize.minimize_scalar(dual, bounds=log_eta_range, method="bounded", options={"xatol": 1e-12})
    eta = scale * math.exp(float(result.x))
    return eta, sample_eta_dual(eta, returns, epsilon, average)


@dataclass(frozen=True)
class EtaDualStudy:
    r"""The eta dual :math:`g(\eta)` (return units) of one set of returns, measured by :func:`eta_dual_study`.

    ``solution``: :func:`jugglelib.ereps.solve_eta`; ``etas``: 81 points from :math:`\eta^*/10` to
    :math:`10\eta^*`; ``derivative_error``: the largest difference there between
    :func:`jugglelib.ereps.eta_dual_derivative` and central differences of :func:`jugglelib.ereps.eta_dual`;
    ``sample_kl``: :math:`\mathrm{KL}(w_\eta\|u) = \epsilon - g'(\eta)` (nats) there; ``generic_eta``,
    ``generic_value``: :func:`generic_eta_minimum`; ``slope_at_root``: the central-difference
    :math:`g'(\eta^*)` of :func:`sample_eta_dual`; ``primal``: :func:`jugglelib.ereps_generic.slsqp_weights`,
    ``primal_difference``: its largest difference from the weights, ``primal_value``: its expected return,
    ``duality_gap``: ``generic_value - primal_value``; ``rescaled_eta``: the generic minimiser for the returns
    times ``scale`` plus ``offset``, ``rescaled_weight_difference``: the largest difference of its softmax
    weights from the weights; ``without_mean``: central-difference derivatives on ``etas`` of the dual without
    its :math:`1/N`, ``lowest_eta``: its generic minimiser, ``lowest_end``: the lower end of that minimiser's
    search range, ``lowest_max_weight``: the largest weight there; ``zoom``, ``g_zoom``: :math:`g` on
    :math:`[\eta^*/2, 2\eta^*]`; ``weight_etas``, ``weights_by_eta`` (one row per :math:`\eta`):
    the weights from :math:`\eta^*/10^{1.5}` to :math:`10^{1.5}\eta^*`."""

    solution: ereps.EtaSolution
    etas: np.ndarray
    derivative_error: float
    sample_kl: np.ndarray
    generic_eta: float
    generic_value: float
    slope_at_root: float
    primal: np.ndarray
    primal_difference: float
    primal_value: float
    duality_gap: float
    rescaled_eta: float
    rescaled_weight_difference: float
    without_mean: np.ndarray
    lowest_eta: float
    lowest_end: float
    lowest_max_weight: float
    zoom: np.ndarray
    g_zoom: list[float]
    weight_etas: np.ndarray
    weights_by_eta: np.ndarray


def _central_difference(function: Callable[[float], float], x: float, step: float = 1e-6) -> float:
    """Central difference of a scalar function with relative step ``step``."""
    return (function(x * (1 + step)) - function(x * (1 - step))) / (2 * step * x)


def eta_dual_study(returns, epsilon: float, scale: float = 1000.0, offset: float = 7.0) -> EtaDualStudy:
    r"""Measure the eta dual :math:`g(\eta) = \eta\epsilon + \eta\log\frac1N\sum_ie^{R_i/\eta}` (return
    units) of ``returns`` with bound ``epsilon`` (nats) against its solution by
    :func:`jugglelib.ereps.solve_eta`: :math:`g'(\eta) = \epsilon - \mathrm{KL}(w_\eta\|u)` against central
    differences (relative step :math:`10^{-6}`), the generic minimiser :func:`generic_eta_minimum` and
    :math:`g'` there, the primal optimum :math:`\max_q\sum_iq_iR_i` s.t. :math:`\mathrm{KL}(q\|u) \le
    \epsilon` by SLSQP (:func:`jugglelib.ereps_generic.slsqp_weights`) and the duality gap, the returns
    rescaled to :math:`\mathrm{scale}\cdot R + \mathrm{offset}` (:math:`\eta^*` scales, the weights
    :math:`\mathrm{softmax}(R/\eta)` do not), and the dual without its :math:`1/N` (no minimiser). It calls
    :mod:`jugglelib.ereps` on purpose: it measures the code's solution. See :class:`EtaDualStudy`."""
    returns = np.asarray(returns, dtype=float)
    solution = ereps.solve_eta(returns, epsilon)
    etas = solution.eta * np.logspace(-1.0, 1.0, 81)
    finite_difference = np.array(
        [_central_difference(lambda e: ereps.eta_dual(e, returns, epsilon), e) for e in etas]
    )
    analytic = np.array([ereps.eta_dual_derivative(e, returns, epsilon) for e in etas])
    generic_eta, generic_value = generic_eta_minimum(returns, epsilon)
    slope_at_root = _central_difference(lambda e: sample_eta_dual(e, returns, epsilon), solution.eta)
    primal = ereps_generic.slsqp_weights(returns, epsilon)
    primal_value = primal @ returns
    rescaled = scale * returns + offset
    rescaled_eta, _ = generic_eta_minimum(rescaled, epsilon)
    rescaled_weights = special.softmax(rescaled / rescaled_eta)
    without_mean = np.array(
        [_central_difference(lambda e: sample_eta_dual(e, returns, epsilon, average=False), e) for e in etas]
    )
    lowest_eta, _ = generic_eta_minimum(returns, epsilon, average=False)
    zoom = solution.eta * np.linspace(0.5, 2.0, 200)
    weight_etas = solution.eta * np.logspace(-3.0, 3.0, 160)  # wide enough to reach both limits, ESS 1 and N
    return EtaDualStudy(
        solution=solution,
        etas=etas,
        derivative_error=float(np.max(np.abs(finite_difference - analytic))),
        sample_kl=epsilon - analytic,
        generic_eta=generic_eta,
        generic_value=generic_value,
        slope_at_root=slope_at_root,
        primal=primal,
        primal_difference=float(np.max(np.abs(primal - solution.weights))),
        primal_value=primal_value,
        duality_gap=generic_value - primal_value,
        rescaled_eta=rescaled_eta,
        rescaled_weight_difference=float(np.max(np.abs(rescaled_weights - solution.weights))),
        without_mean=without_mean,
        lowest_eta=lowest_eta,
        # the lower end of generic_eta_minimum's search range, exp(-12) times the returns' range
        lowest_end=float(np.ptp(returns)) * math.exp(-12.0),
        lowest_max_weight=float(ereps.reps_weights(returns, lowest_eta).max()),
        zoom=zoom,
        g_zoom=[ereps.eta_dual(e, returns, epsilon) for e in zoom],
        weight_etas=weight_etas,
        weights_by_eta=np.array([ereps.reps_weights(returns, e) for e in weight_etas]),
    )


# ---------------------------------------------------------------------------------------------------
# Step 1: the printed eta dual, eta eps + eta log sum_i pi_k(theta_i) exp(R_i / eta)
# ---------------------------------------------------------------------------------------------------


def _printed_weights(eta: float, returns: np.ndarray, log_density: np.ndarray) -> np.ndarray:
    """v_i = pi_k(theta_i) exp(R_i/eta) / sum_j pi_k(theta_j) exp(R_j/eta), the printed dual's own weights."""
    return special.softmax(log_density + returns / eta)


def printed_eta_dual(eta: float, returns, log_density, epsilon: float) -> float:
    r"""The eta dual as printed [ploeger2020, Sec. 4.2 and App. A], taken literally:
    :math:`g_p(\eta) = \eta\epsilon + \eta\log\sum_i \pi_k(\theta_i)\exp(R_i/\eta)` (return units).

    ``log_density[i]`` is :math:`\log\pi_k(\theta_i)` in the units the parameters are measured in.
    """
    returns, log_density = np.asarray(returns, dtype=float), np.asarray(log_density, dtype=float)
    return eta * epsilon + eta * float(special.logsumexp(log_density + returns / eta))


def printed_eta_dual_derivative(eta: float, returns, log_density, epsilon: float) -> float:
    r""":math:`g_p'(\eta) = \epsilon + \mathbb E_v[\log\pi_k(\theta)] + H(v)` (dimensionless), ``v`` the
    printed dual's weights :math:`v_i \propto \pi_k(\theta_i)\exp(R_i/\eta)`.

    It increases from :math:`\epsilon + \log\pi_k(\theta_{best})` (:math:`\eta \to 0`) to
    :math:`\epsilon + \log\sum_i\pi_k(\theta_i)` (:math:`\eta\to\infty`); a change of the parameters' unit
    by a factor ``c`` shifts it by :math:`-n\log c`.
    """
    returns, log_density = np.asarray(returns, dtype=float), np.asarray(log_density, dtype=float)
    weights = _printed_weights(eta, returns, log_density)
    positive = weights > 0.0
    entropy = -float(weights[positive] @ np.log(weights[positive]))
    return epsilon + float(weights @ log_density) + entropy


def printed_eta_minimiser(returns, log_density, epsilon: float) -> float:
    r"""Where :func:`printed_eta_dual` is least over :math:`\eta > 0`: ``0.0`` when
    :math:`\epsilon \ge -\log\pi_k(\theta_{best})` (the dual increases everywhere: no minimiser, its
    infimum is approached as :math:`\eta \to 0`), ``inf`` when :math:`\epsilon \le -\log\sum_i\pi_k(\theta_i)`
    (it decreases everywhere; below that bound it is unbounded below, its slope tending to
    :math:`\epsilon + \log\sum_i\pi_k(\theta_i) < 0`: the primal, eREPS against the reference
    distribution :math:`\propto\pi_k(\theta_i)` with the bound :math:`\epsilon + \log\sum_i\pi_k(\theta_i)`, is
    infeasible), otherwise the interior root
    of :func:`printed_eta_dual_derivative`, found by Brent's method inside a bracket whose end signs are
    verified (the result never sits at a search bound; a root beyond 1e-300 or 1e260 of the returns'
    range is reported as 0 or inf). Returns with a tie at the best are not supported.
    """
    returns, log_density = np.asarray(returns, dtype=float), np.asarray(log_density, dtype=float)
    best = int(np.argmax(returns))
    if np.sum(returns == returns[best]) > 1:
        raise ValueError("returns tie at the best value; printed_eta_minimiser needs a unique best return")
    if epsilon + log_density[best] >= 0.0:
        return 0.0
    if epsilon + float(special.logsumexp(log_density)) <= 0.0:
        return math.inf

    def derivative(log_eta: float) -> float:
        return printed_eta_dual_derivative(math.exp(log_eta), returns, log_density, epsilon)

    low = high = math.log(float(np.ptp(returns)))
    while derivative(low) >= 0.0:  # ends when eta is small enough for the weights to sit on the best
        low -= 1.0
        if low < _LOG_ETA_RANGE[0]:  # the root lies below 1e-300 of the returns' range: eta -> 0
            return 0.0
    while derivative(high) <= 0.0:
        high += 1.0
        if high > _LOG_ETA_RANGE[1]:  # the root lies beyond 1e260 of the returns' range: eta -> inf
            return math.inf
    return math.exp(optimize.brentq(derivative, low, high, xtol=1e-14, rtol=1e-15))


def log_density_in_unit(thetas, mean_k, cov_k, c: float) -> np.ndarray:
    r""":math:`\log\pi_k(\theta_i)` (nats) with the parameters measured in a unit ``c`` times smaller
    (:math:`\theta' = c\theta`): the density of :math:`\mathcal N(c\mu_k, c^2\Sigma_k)` at :math:`c\theta_i`,
    i.e. :math:`\log\pi_k(\theta_i) - n\log c` (a density carries the inverse unit of its variable)."""
    thetas, mean_k, cov_k = (np.asarray(a, dtype=float) for a in (thetas, mean_k, cov_k))
    return stats.multivariate_normal(mean_k * c, cov_k * c**2).logpdf(thetas * c)


@dataclass(frozen=True)
class PrintedEtaUnits:
    r"""The printed eta dual across units of the parameters, measured by :func:`printed_eta_units`.

    ``shift``: :math:`g_p(\eta)` in unit ``shift_unit`` minus in the original unit (return units; an
    identity gives :math:`-n\eta\log c`); ``units``: the unit factors :math:`c`; ``printed_eta``: the printed
    dual's minimiser in each (:func:`printed_eta_minimiser`: 0, interior or ``inf``), ``printed_kl``:
    :math:`\mathrm{KL}(w_\eta\|u)` (nats) of its weights (0 where :math:`\eta = \infty`); ``interior``,
    ``interior_eta``, ``interior_kl``, ``slopes``: the same at chosen units, with :math:`g_p'` there;
    ``degenerate``: the minimiser in radians (``"rad"``, :math:`c = 1`) and degrees (``"deg"``,
    :math:`c = 180/\pi`); ``correct``: the correct dual's solution (:func:`jugglelib.ereps.solve_eta`, the
    same in every unit)."""

    shift: float
    units: np.ndarray
    printed_eta: np.ndarray
    printed_kl: np.ndarray
    interior: tuple[float, ...]
    interior_eta: list[float]
    interior_kl: list[float]
    slopes: list[float]
    degenerate: dict[str, float]
    correct: ereps.EtaSolution


def printed_eta_units(
    thetas,
    returns,
    mean_k,
    cov_k,
    epsilon: float,
    units,
    interior: tuple[float, ...] = (3.0, 6.0),
    shift_eta: float = 0.7,
    shift_unit: float = 3.0,
) -> PrintedEtaUnits:
    r"""Solve the paper's printed eta dual :math:`g_p(\eta) = \eta\epsilon + \eta\log\sum_i\pi_k(\theta_i)
    e^{R_i/\eta}` (:func:`printed_eta_dual`) with the density :math:`\pi_k(\theta_i)` in each unit factor
    :math:`c` of ``units`` (:func:`log_density_in_unit`), and compare with the correct dual, which has no
    density and so no unit. See :class:`PrintedEtaUnits`."""
    returns = np.asarray(returns, dtype=float)

    def log_density(c: float) -> np.ndarray:
        return log_density_in_unit(thetas, mean_k, cov_k, c)

    def kl_at(eta: float) -> float:
        return ereps.kl_to_uniform(ereps.reps_weights(returns, eta))

    shift = printed_eta_dual(shift_eta, returns, log_density(shift_unit), epsilon) - printed_eta_dual(
        shift_eta, returns, log_density(1.0), epsilon
    )
    units = np.asarray(units, dtype=float)
    printed_eta = np.array([printed_eta_minimiser(returns, log_density(c), epsilon) for c in units])
    printed_kl = np.array([kl_at(e) if math.isfinite(e) else 0.0 for e in printed_eta])
    interior_eta = [printed_eta_minimiser(returns, log_density(c), epsilon) for c in interior]
    slopes = [
        printed_eta_dual_derivative(e, returns, log_density(c), epsilon)
        for e, c in zip(interior_eta, interior, strict=True)
    ]
    degenerate = {
        name: printed_eta_minimiser(returns, log_density(c), epsilon)
        for name, c in (("rad", 1.0), ("deg", 180 / math.pi))
    }
    return PrintedEtaUnits(
        shift=shift,
        units=units,
        printed_eta=printed_eta,
        printed_kl=printed_kl,
        interior=tuple(interior),
        interior_eta=interior_eta,
        interior_kl=[kl_at(e) for e in interior_eta],
        slopes=slopes,
        degenerate=degenerate,
        correct=ereps.solve_eta(returns, epsilon),
    )


# ---------------------------------------------------------------------------------------------------
# Step 2: the M-step Lagrangian, term by term
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KLTerms:
    r"""The four terms of :math:`2\,\mathrm{KL}(\mathcal N(\mu_k,\Sigma_k)\|\mathcal N(\mu,\Sigma)) =
    \mathrm{tr}(\Sigma^{-1}\Sigma_k) + (\mu-\mu_k)^T\Sigma^{-1}(\mu-\mu_k) - n + \log(|\Sigma|/|\Sigma_k|)`
    (all dimensionless; ``log_det_ratio`` in nats)."""

    trace: float
    quadratic: float
    dimension: int
    log_det_ratio: float

    def as_vector(self) -> np.ndarray:
        """(trace, quadratic, n, log det ratio), the order of :data:`CORRECT_SIGNS`."""
        return np.array([self.trace, self.quadratic, float(self.dimension), self.log_det_ratio])

    def kl(self) -> float:
        """:math:`\\tfrac12(\\mathrm{tr} + \\mathrm{quad} - n + \\log\\text{ratio})` in nats."""
        return 0.5 * (self.trace + self.quadratic - self.dimension + self.log_det_ratio)

    def bracket(self, epsilon: float, signs) -> float:
        r""":math:`2\epsilon + s_1\,\mathrm{tr} + s_2\,\mathrm{quad} + s_3\,n + s_4\log\text{ratio}`, the bracket
        that :math:`\xi/2` multiplies in the Lagrangian; :data:`CORRECT_SIGNS` give :math:`2(\epsilon - \mathrm{KL})`."""
        return 2.0 * epsilon + float(np.asarray(signs, dtype=float) @ self.as_vector())


# xi/2 [2 eps - tr - quad + n - log ratio] = xi (eps - KL): the corrected Lagrangian
CORRECT_SIGNS = (-1, -1, +1, -1)
# xi/2 [2 eps - tr(S^-1 S_k) - n + log(S_{k+1}/S_k) + (mu - mu_k)^T S^-1 (mu - mu_k)] [ploeger2020, App. A]
PRINTED_SIGNS = (-1, +1, -1, +1)


def kl_terms(mean, cov, mean_k, cov_k) -> KLTerms:
    """The four KL terms of :class:`KLTerms` for the new Gaussian (``mean``, ``cov``) against the old one.

    ``cov`` may be any invertible matrix (also not symmetric: :func:`numerical_gradient` perturbs single
    entries); computed with ``solve`` and ``slogdet``.
    """
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    mean_k, cov_k = np.asarray(mean_k, dtype=float), np.asarray(cov_k, dtype=float)
    step = mean - mean_k
    _, logdet = np.linalg.slogdet(cov)
    _, logdet_k = np.linalg.slogdet(cov_k)
    return KLTerms(
        trace=float(np.trace(np.linalg.solve(cov, cov_k))),
        quadratic=float(step @ np.linalg.solve(cov, step)),
        dimension=int(mean.shape[0]),
        log_det_ratio=float(logdet - logdet_k),
    )


def weighted_log_likelihood(thetas, weights, mean, cov) -> float:
    r""":math:`\sum_i w_i\log\mathcal N(\theta_i|\mu,\Sigma) = -\tfrac12[n\log 2\pi + \log|\Sigma| +
    \sum_i w_i(\theta_i-\mu)^T\Sigma^{-1}(\theta_i-\mu)]` (nats, :math:`\sum_i w_i = 1`), via ``solve``."""
    thetas, weights = np.asarray(thetas, dtype=float), np.asarray(weights, dtype=float)
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    centred = thetas - mean
    _, logdet = np.linalg.slogdet(cov)
    distances = np.sum(centred * np.linalg.solve(cov, centred.T).T, axis=1)
    return -0.5 * (mean.shape[0] * math.log(2.0 * math.pi) + logdet + float(weights @ distances))


def mstep_lagrangian(
    mean, cov, xi: float, thetas, weights, mean_k, cov_k, epsilon: float, signs=CORRECT_SIGNS
) -> float:
    r"""The M-step Lagrangian :math:`L = \sum_i w_i\log\mathcal N(\theta_i|\mu,\Sigma) + \tfrac\xi2\,B`, with
    ``B`` the :meth:`KLTerms.bracket` for the given ``signs`` (nats). :data:`CORRECT_SIGNS` give
    :math:`L = \sum_i w_i\log\mathcal N + \xi(\epsilon - \mathrm{KL}(\pi_k\|\mathcal N(\mu,\Sigma)))`;
    :data:`PRINTED_SIGNS` the paper's printed one."""
    terms = kl_terms(mean, cov, mean_k, cov_k)
    return weighted_log_likelihood(thetas, weights, mean, cov) + 0.5 * xi * terms.bracket(epsilon, signs)


def printed_xi_objective(xi: float, thetas, weights, mean_k, cov_k, epsilon: float) -> float:
    r"""The objective the paper maximises over xi [ploeger2020, Sec. 4.2 and App. A], taken literally:
    :math:`-\log|\Sigma| - \sum_i w_i(\theta_i-\mu)^T\Sigma^{-1}(\theta_i-\mu) + \xi[2\epsilon -
    \mathrm{tr}(\Sigma^{-1}\Sigma_k) - n + \log(|\Sigma|/|\Sigma_k|) + (\mu-\mu_k)^T\Sigma^{-1}(\mu-\mu_k)]`
    at the closed-form :math:`\mu(\xi), \Sigma(\xi)` (:func:`jugglelib.ereps.constrained_fit`; the log of
    the printed matrix ratio read as the log of the determinant ratio). It equals
    :math:`2L_{printed} + n\log 2\pi`."""
    mean, cov = ereps.constrained_fit(xi, thetas, weights, mean_k, cov_k)
    printed = mstep_lagrangian(mean, cov, xi, thetas, weights, mean_k, cov_k, epsilon, PRINTED_SIGNS)
    return 2.0 * printed + mean.shape[0] * math.log(2.0 * math.pi)


def printed_xi_argmax(thetas, weights, mean_k, cov_k, epsilon: float, grid) -> float:
    r"""Where :func:`printed_xi_objective` is largest over :math:`\xi \ge 0`: the best point of the
    increasing ``grid`` (which starts at 0), refined by a bounded scalar maximiser between its grid
    neighbours when it is interior. ``0.0`` when the grid's best point is :math:`\xi = 0`, ``inf``
    when it is the grid's last point (the objective still rises there: for :math:`n < \epsilon` it
    grows like :math:`\xi(2\epsilon - 2n)`)."""
    grid = np.asarray(grid, dtype=float)
    problem = (thetas, weights, mean_k, cov_k, epsilon)
    values = np.array([printed_xi_objective(x, *problem) for x in grid])
    best = int(np.argmax(values))
    if best == 0:
        return 0.0
    if best == grid.shape[0] - 1:
        return math.inf
    result = optimize.minimize_scalar(
        lambda log_xi: -printed_xi_objective(math.exp(log_xi), *problem),
        bounds=(math.log(grid[best - 1]) if best > 1 else math.log(grid[1]) - 10.0, math.log(grid[best + 1])),
        method="bounded",
        options={"xatol": 1e-12},
    )
    return math.exp(float(result.x))


def generic_xi_minimum(
    thetas, weights, mean_k, cov_k, epsilon: float, log_xi_range: tuple[float, float] = (-12.0, 8.0)
) -> tuple[float, float]:
    r"""Minimise the xi dual :math:`h(\xi) = L(\mu(\xi), \Sigma(\xi), \xi)` (nats) with a generic bounded
    scalar minimiser on :math:`\log\xi` in ``log_xi_range`` (``scipy.optimize.minimize_scalar``), with
    :math:`\mu(\xi), \Sigma(\xi)` from :func:`mixture_moments` and :math:`L` from :func:`mstep_lagrangian`:
    no derivative, no root finder, nothing from :mod:`jugglelib.ereps`. Returns ``(xi, h(xi))``; a result
    at the lower end of the range means :math:`\xi^* = 0` (the bound inactive)."""

    def dual(log_xi: float) -> float:
        xi = math.exp(log_xi)
        mean, cov = mixture_moments(xi, thetas, weights, mean_k, cov_k)
        return mstep_lagrangian(mean, cov, xi, thetas, weights, mean_k, cov_k, epsilon)

    result = optimize.minimize_scalar(dual, bounds=log_xi_range, method="bounded", options={"xatol": 1e-12})
    return math.exp(float(result.x)), float(result.fun)


def paper_gradients(mean, cov, xi: float, thetas, weights, mean_k, cov_k) -> tuple[np.ndarray, np.ndarray]:
    r"""The two gradient lines as printed [ploeger2020, App. A], read with :math:`\theta_i` for the printed
    :math:`\theta` and :math:`k+1` for :math:`t+1`:
    :math:`\nabla_\mu L = \Sigma^{-1}[\sum_i w_i\theta_i + \xi\mu_k - (\xi+1)\mu]` and
    :math:`\nabla_\Sigma L = \Sigma^{-1}(\Sigma_s + \xi\Sigma_k + \xi dd^T - (\xi+1)\Sigma)\Sigma^{-1}`, with
    :math:`d = \mu - \mu_k` and :math:`\Sigma_s` the weighted scatter about :math:`\mu`.
    Returns ``(gradient_mean, gradient_cov)``."""
    thetas, weights = np.asarray(thetas, dtype=float), np.asarray(weights, dtype=float)
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    mean_k, cov_k = np.asarray(mean_k, dtype=float), np.asarray(cov_k, dtype=float)
    precision = np.linalg.inv(cov)
    gradient_mean = precision @ (weights @ thetas + xi * mean_k - (xi + 1.0) * mean)
    centred = thetas - mean
    scatter = (centred * weights[:, None]).T @ centred
    step = mean - mean_k
    inner = scatter + xi * cov_k + xi * np.outer(step, step) - (xi + 1.0) * cov
    return gradient_mean, precision @ inner @ precision


def numerical_gradient(function: Callable[[np.ndarray], float], x, step: float = 1e-6) -> np.ndarray:
    """Central differences of a scalar ``function`` at ``x`` (any shape), entry by entry; ``x`` is not modified."""
    x = np.array(x, dtype=float)
    gradient = np.zeros_like(x)
    for index in np.ndindex(x.shape):
        h = step * max(1.0, abs(x[index]))
        plus, minus = x.copy(), x.copy()
        plus[index] += h
        minus[index] -= h
        gradient[index] = (function(plus) - function(minus)) / (2.0 * h)
    return gradient


def lagrangian_gradients(
    mean, cov, xi: float, thetas, weights, mean_k, cov_k, epsilon: float, signs=CORRECT_SIGNS
) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of :func:`mstep_lagrangian` with respect to ``mean`` and to every entry of
    ``cov`` (the gradient with respect to an unconstrained matrix), to check gradient formulas against."""

    def of_mean(m: np.ndarray) -> float:
        return mstep_lagrangian(m, cov, xi, thetas, weights, mean_k, cov_k, epsilon, signs)

    def of_cov(c: np.ndarray) -> float:
        return mstep_lagrangian(mean, c, xi, thetas, weights, mean_k, cov_k, epsilon, signs)

    return numerical_gradient(of_mean, mean), numerical_gradient(of_cov, cov)


def mixture_moments(xi: float, thetas, weights, mean_k, cov_k) -> tuple[np.ndarray, np.ndarray]:
    r"""Mean and covariance of the mixture :math:`(\sum_i w_i\delta_{\theta_i} + \xi\pi_k)/(1+\xi)`.

    Its first two moments are :math:`(\mu_s + \xi\mu_k)/(1+\xi)` and
    :math:`(\sum_i w_i\theta_i\theta_i^T + \xi(\Sigma_k + \mu_k\mu_k^T))/(1+\xi)`; the constrained M-step's
    closed form is the Gaussian with these moments (the Lagrangian is :math:`(1+\xi)` times the expected
    log-density under the mixture, up to a constant).
    """
    thetas, weights = np.asarray(thetas, dtype=float), np.asarray(weights, dtype=float)
    mean_k, cov_k = np.asarray(mean_k, dtype=float), np.asarray(cov_k, dtype=float)
    mean = (weights @ thetas + xi * mean_k) / (1.0 + xi)
    second = ((thetas * weights[:, None]).T @ thetas + xi * (cov_k + np.outer(mean_k, mean_k))) / (1.0 + xi)
    return mean, second - np.outer(mean, mean)


# the four terms of the bracket, in the order of the sign vectors
SIGN_TERMS = ("trace", "quadratic", "n", "log det")


def matching_signs(terms: KLTerms, target: float, epsilon: float) -> list[tuple[int, ...]]:
    r"""Of the 16 sign vectors :math:`(s_1, s_2, s_3, s_4) \in \{-1, 1\}^4` of :meth:`KLTerms.bracket`, those
    whose bracket :math:`2\epsilon + s_1\,\mathrm{tr} + s_2\,\mathrm{quad} + s_3\,n + s_4\log\text{ratio}`
    (nats) equals ``target`` to a relative :math:`10^{-9}` (of :math:`\max(1, |\mathrm{target}|)`). With
    ``target`` :math:`= 2(\epsilon - \mathrm{KL})` only :data:`CORRECT_SIGNS` should remain."""
    return [
        tuple(int(s) for s in signs)
        for signs in np.array(np.meshgrid(*[[-1, 1]] * 4)).T.reshape(-1, 4)
        if abs(terms.bracket(epsilon, signs) - target) < 1e-9 * max(1.0, abs(target))
    ]


def printed_sign_errors() -> list[str]:
    """The terms of :data:`SIGN_TERMS` whose sign in :data:`PRINTED_SIGNS` differs from :data:`CORRECT_SIGNS`."""
    return [term for term, a, b in zip(SIGN_TERMS, CORRECT_SIGNS, PRINTED_SIGNS, strict=True) if a != b]


def gradient_line_errors(
    mean, cov, xi: float, thetas, weights, mean_k, cov_k, epsilon: float
) -> tuple[float, float, float]:
    r"""The paper's gradient lines (:func:`paper_gradients`) at the point (``mean``, ``cov``, ``xi``) against
    central differences (:func:`lagrangian_gradients`) of the corrected and of the printed Lagrangian.
    Returns ``(mean_error, cov_error, printed_error)``: the largest absolute differences of
    :math:`\nabla_\mu L` and of :math:`2\nabla_\Sigma L` (the printed :math:`\Sigma` line lacks a factor
    1/2) from the corrected Lagrangian's, and of :math:`\nabla_\mu L` from the printed Lagrangian's (nats
    per unit of the parameters, or per squared unit)."""
    paper_mean, paper_cov = paper_gradients(mean, cov, xi, thetas, weights, mean_k, cov_k)
    problem = (thetas, weights, mean_k, cov_k, epsilon)
    corrected = lagrangian_gradients(mean, cov, xi, *problem)
    printed = lagrangian_gradients(mean, cov, xi, *problem, PRINTED_SIGNS)
    return (
        float(np.max(np.abs(corrected[0] - paper_mean))),
        float(np.max(np.abs(2.0 * corrected[1] - paper_cov))),
        float(np.max(np.abs(printed[0] - paper_mean))),
    )


def closed_form_residuals(
    thetas, weights, mean_k, cov_k, epsilon: float, xis=(0.1, 1.0, 10.0)
) -> tuple[float, float]:
    r"""How well the closed form :math:`\mu(\xi), \Sigma(\xi)` (:func:`jugglelib.ereps.constrained_fit`)
    solves the M-step at each of ``xis``. Returns ``(stationarity, mixture_error)``: the largest
    :math:`|\nabla L|` (central differences, :func:`lagrangian_gradients`) of the corrected Lagrangian there,
    and the largest difference from the mixture's moments (:func:`mixture_moments`)."""
    stationarity, mixture_error = 0.0, 0.0
    for x in xis:
        fit = ereps.constrained_fit(x, thetas, weights, mean_k, cov_k)
        gradients = lagrangian_gradients(*fit, x, thetas, weights, mean_k, cov_k, epsilon)
        stationarity = max(stationarity, *(np.max(np.abs(g)) for g in gradients))
        moments = mixture_moments(x, thetas, weights, mean_k, cov_k)
        mixture_error = max(
            mixture_error, *(np.max(np.abs(a - b)) for a, b in zip(fit, moments, strict=True))
        )
    return float(stationarity), float(mixture_error)


# ---------------------------------------------------------------------------------------------------
# Section 3.4 of notebook 02: the xi dual h(xi) and the printed xi objective, measured
# ---------------------------------------------------------------------------------------------------

# the xi grid on which notebook 02 looks for the printed objective's argmax (0, then 1e-8 to 1e6)
PRINTED_XI_GRID = np.r_[0.0, np.logspace(-8, 6, 300)]


@dataclass(frozen=True)
class XiDualStudy:
    r"""The xi dual :math:`h(\xi)` (nats) of one problem, measured by :func:`xi_dual_study`.

    ``xis``, ``kl_of_xi``: :math:`\mathrm{KL}(\pi_k\|\pi(\xi))` (nats) on a log grid of :math:`\xi`;
    ``derivative_errors``: relative errors of :math:`h'(\xi) = \epsilon - \mathrm{KL}` against central
    differences at :math:`\xi = 0.01, 0.1, 1, 10`; ``zoom_xi``, ``h_zoom``: :math:`h` on
    :math:`[\xi^*/2, 2\xi^*]`; ``h_star``: :math:`h(\xi^*)`; ``generic_xi``, ``generic_kl``: the generic
    scalar minimiser of :func:`generic_xi_minimum` and the KL there (plain numpy); ``far``:
    :math:`h(\xi)/\xi` at :math:`\xi = 10^4, 10^6, 10^8` (tends to :math:`\epsilon`); ``plot_xi``,
    ``printed_values``: :func:`printed_xi_objective` (nats) at :math:`\xi = 0` and on :math:`10^{-4}` to
    :math:`10^2`."""

    xis: np.ndarray
    kl_of_xi: np.ndarray
    derivative_errors: list[float]
    zoom_xi: np.ndarray
    h_zoom: np.ndarray
    h_star: float
    generic_xi: float
    generic_kl: float
    far: list[float]
    plot_xi: np.ndarray
    printed_values: list[float]


def xi_dual_study(thetas, weights, mean_k, cov_k, epsilon: float, xi_star: float) -> XiDualStudy:
    r"""Measure the xi dual :math:`h(\xi) = L(\mu(\xi), \Sigma(\xi), \xi)` (nats) of one problem around its
    minimiser ``xi_star`` (dimensionless): the KL of the closed form along :math:`\xi`, the derivative
    :math:`h'(\xi) = \epsilon - \mathrm{KL}(\pi_k\|\pi(\xi))` against central differences (relative step
    :math:`10^{-6}`) of :func:`jugglelib.ereps.xi_dual`, :math:`h` near ``xi_star``, the generic minimiser
    :func:`generic_xi_minimum` with the KL there from :func:`mixture_moments` and :func:`kl_terms`, the
    ratio :math:`h(\xi)/\xi \to \epsilon` for large :math:`\xi`, and the printed objective
    :func:`printed_xi_objective` for a plot. See :class:`XiDualStudy`."""
    problem = (thetas, weights, mean_k, cov_k)
    xis = np.logspace(-4, 6, 300)
    kl_of_xi = np.array([ereps.kl_gaussian(mean_k, cov_k, *ereps.constrained_fit(x, *problem)) for x in xis])
    derivative_errors = []
    for x in (0.01, 0.1, 1.0, 10.0):
        numeric_slope = _central_difference(lambda v: ereps.xi_dual(v, *problem, epsilon), x)
        exact = epsilon - ereps.kl_gaussian(mean_k, cov_k, *ereps.constrained_fit(x, *problem))
        derivative_errors.append(abs(numeric_slope - exact) / max(1.0, abs(exact)))
    zoom_xi = xi_star * np.linspace(0.5, 2.0, 201)
    h_zoom = np.array([ereps.xi_dual(x, *problem, epsilon) for x in zoom_xi])
    h_star = ereps.xi_dual(xi_star, *problem, epsilon)
    generic_xi, _ = generic_xi_minimum(*problem, epsilon)
    generic_kl = kl_terms(*mixture_moments(generic_xi, *problem), mean_k, cov_k).kl()
    far = [ereps.xi_dual(x, *problem, epsilon) / x for x in (1e4, 1e6, 1e8)]
    plot_xi = np.concatenate([[0.0], np.logspace(-4, 2, 200)])  # xi = 0 included: the plain fit
    printed_values = [printed_xi_objective(x, *problem, epsilon) for x in plot_xi]
    return XiDualStudy(
        xis,
        kl_of_xi,
        derivative_errors,
        zoom_xi,
        h_zoom,
        h_star,
        generic_xi,
        generic_kl,
        far,
        plot_xi,
        printed_values,
    )


@dataclass(frozen=True)
class PrintedXiLanding:
    r"""Where the printed xi objective's best grid point lands (:func:`printed_xi_landing`): ``xi``
    (dimensionless), whether the objective ``falls`` strictly along the whole grid, ``kl`` (nats) of the
    closed form there, and the corrected dual's ``xi_star`` and ``kl_star``."""

    xi: float
    falls: bool
    kl: float
    xi_star: float
    kl_star: float


def printed_xi_landing(
    thetas, weights, mean_k, cov_k, epsilon: float, grid=PRINTED_XI_GRID
) -> PrintedXiLanding:
    r"""The best point of ``grid`` for :func:`printed_xi_objective` (no refinement), whether the objective
    falls strictly along ``grid``, the KL :math:`\mathrm{KL}(\pi_k\|\pi(\xi))` (nats) of the closed form
    there, and the corrected dual's solution (:func:`jugglelib.ereps.solve_xi`)."""
    grid = np.asarray(grid, dtype=float)
    problem = (thetas, weights, mean_k, cov_k, epsilon)
    printed = np.array([printed_xi_objective(x, *problem) for x in grid])
    landing = float(grid[int(np.argmax(printed))])
    kl_there = ereps.kl_gaussian(mean_k, cov_k, *ereps.constrained_fit(landing, *problem[:4]))
    correct = ereps.solve_xi(*problem)
    return PrintedXiLanding(landing, bool(np.all(np.diff(printed) < 0)), kl_there, correct.xi, correct.kl)


@dataclass(frozen=True)
class PrintedXiCase:
    r"""The printed xi objective's argmax on one random problem (:func:`printed_xi_case`).

    ``dimension`` n, ``count`` N, ``epsilon`` (nats); ``peak``: :func:`printed_xi_argmax` (0, interior or
    ``inf``); where it is finite, ``slope``: the central-difference derivative of the printed objective
    there (nats; relative step :math:`10^{-5}`), ``kl_peak``: :math:`\mathrm{KL}(\pi_k\|\pi(\xi))` (nats)
    and ``likelihood_peak``: the weighted log-likelihood (nats) of the closed form there (``nan``
    otherwise); ``xi_star``, ``kl_star``, ``likelihood_star``: the same at the corrected dual's optimum."""

    dimension: int
    count: int
    epsilon: float
    peak: float
    slope: float
    kl_peak: float
    likelihood_peak: float
    xi_star: float
    kl_star: float
    likelihood_star: float

    def summary(self, likelihood: bool = False) -> str:
        """One line with the numbers (the weighted log-likelihoods only when ``likelihood``)."""
        text = f"n = {self.dimension}, N = {self.count}, eps = {self.epsilon}: printed argmax xi = {self.peak:.4g}"
        if math.isfinite(self.peak):
            text += f" (central-difference slope {self.slope:.1e}), KL there {self.kl_peak:.4g} nats"
        text += f"; corrected dual: xi* = {self.xi_star:.4g}, KL = {self.kl_star:.4f}"
        if likelihood:
            text += f"; weighted log-likelihood {self.likelihood_peak:.4f} there, {self.likelihood_star:.4f} at xi*"
        return text


def printed_xi_case(
    rng: np.random.Generator, dimension: int, count: int, epsilon: float, grid=PRINTED_XI_GRID
) -> PrintedXiCase:
    r"""Draw a problem with :func:`random_problem` (``count`` rollouts in ``dimension``), weight it by
    :func:`jugglelib.ereps.solve_eta` with bound ``epsilon``, and measure the printed xi objective's argmax
    (:func:`printed_xi_argmax` on ``grid``) against the corrected dual's optimum
    (:func:`jugglelib.ereps.solve_xi`). See :class:`PrintedXiCase`."""
    thetas, returns, mean_k, cov_k = random_problem(rng, dimension, count)
    problem = (thetas, ereps.solve_eta(returns, epsilon).weights, mean_k, cov_k, epsilon)
    peak = printed_xi_argmax(*problem, grid)
    correct = ereps.solve_xi(*problem)
    slope = kl_peak = likelihood_peak = math.nan
    if math.isfinite(peak):
        fit = ereps.constrained_fit(peak, *problem[:4])
        kl_peak = ereps.kl_gaussian(mean_k, cov_k, *fit)
        slope = _central_difference(lambda x: printed_xi_objective(x, *problem), peak, step=1e-5)
        likelihood_peak = ereps.weighted_log_likelihood(thetas, problem[1], *fit)
    likelihood_star = ereps.weighted_log_likelihood(thetas, problem[1], correct.mean, correct.cov)
    return PrintedXiCase(
        dimension,
        count,
        epsilon,
        peak,
        slope,
        kl_peak,
        likelihood_peak,
        correct.xi,
        correct.kl,
        likelihood_star,
    )


# ---------------------------------------------------------------------------------------------------
# The continuous problem for a quadratic return (what sample-based eREPS tends to as N grows)
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class QuadraticLimit:
    r"""The continuous step 1 for :math:`\pi_k = \mathcal N(0, I_n)` and :math:`R(\theta) = -|\theta - t|^2`.

    ``eta``: :math:`\eta^*` (return units); the reweighted policy
    :math:`\pi^* \propto \pi_k\exp(R/\eta^*) = \mathcal N(` ``mean``, ``variance`` :math:`I)`;
    ``kl_forward`` :math:`= \mathrm{KL}(\pi^*\|\pi_k) = \epsilon`; ``kl_reverse``
    :math:`= \mathrm{KL}(\pi_k\|\pi^*)`, the KL that plain eREPS's weighted fit tends to as :math:`N\to\infty`.
    """

    eta: float
    mean: np.ndarray
    variance: float
    kl_forward: float
    kl_reverse: float


def _reweighted(eta: float, target: np.ndarray) -> tuple[np.ndarray, float]:
    """pi_k exp(R/eta) for pi_k = N(0, I), R = -|theta - t|^2: precision (1 + 2/eta) I, mean 2t/(eta + 2)."""
    return 2.0 * target / (eta + 2.0), eta / (eta + 2.0)


def _kl_isotropic(mean0, variance0, mean1, variance1, n: int) -> float:
    """KL(N(mean0, variance0 I) || N(mean1, variance1 I)) in nats."""
    step = np.asarray(mean1) - np.asarray(mean0)
    ratio = variance0 / variance1
    return 0.5 * (n * ratio + float(step @ step) / variance1 - n - n * math.log(ratio))


def quadratic_limit(target, epsilon: float) -> QuadraticLimit:
    r"""Solve the continuous step 1 in closed form for :math:`\pi_k = \mathcal N(0, I_n)`,
    :math:`R(\theta) = -|\theta - t|^2`.

    Completing the square, :math:`\pi_k(\theta)e^{R/\eta} \propto \mathcal N(\theta; 2t/(\eta+2),
    \tfrac{\eta}{\eta+2}I)` and :math:`\mathbb E_{\pi_k}[e^{R/\eta}] = (1+2/\eta)^{-n/2}e^{-|t|^2/(\eta+2)}`.
    :math:`\eta^*` is the root of :math:`\mathrm{KL}(\pi^*_\eta\|\pi_k) = \epsilon`, which falls strictly
    from :math:`\infty` (:math:`\eta\to0`) to 0 (:math:`\eta\to\infty`); Brent's method on
    :math:`\log\eta` inside a bracket whose end signs are checked.
    """
    target = np.asarray(target, dtype=float)
    n = target.shape[0]
    origin = np.zeros(n)

    def excess(log_eta: float) -> float:
        mean, variance = _reweighted(math.exp(log_eta), target)
        return _kl_isotropic(mean, variance, origin, 1.0, n) - epsilon

    low, high = -1.0, 1.0
    while excess(low) <= 0.0:
        low -= 2.0
    while excess(high) >= 0.0:
        high += 2.0
    eta = math.exp(optimize.brentq(excess, low, high, xtol=1e-14, rtol=1e-15))
    mean, variance = _reweighted(eta, target)
    return QuadraticLimit(
        eta=eta,
        mean=mean,
        variance=variance,
        kl_forward=_kl_isotropic(mean, variance, origin, 1.0, n),
        kl_reverse=_kl_isotropic(origin, 1.0, mean, variance, n),
    )


def quadratic_eta_dual(eta: float, target, epsilon: float) -> float:
    r"""The continuous eta dual :math:`g_\infty(\eta) = \eta\epsilon + \eta\log\mathbb E_{\pi_k}[e^{R/\eta}]
    = \eta\epsilon - \tfrac{n\eta}2\log(1+2/\eta) - \eta|t|^2/(\eta+2)` for the problem of
    :func:`quadratic_limit` (return units)."""
    target = np.asarray(target, dtype=float)
    n = target.shape[0]
    return eta * epsilon - 0.5 * n * eta * math.log1p(2.0 / eta) - eta * float(target @ target) / (eta + 2.0)


@dataclass(frozen=True)
class PlainLimitStudy:
    r"""Plain eREPS on the quadratic problem of :func:`quadratic_limit` for growing N (:func:`plain_limit_study`).

    ``targets`` (draws, n) and their continuous solutions ``limits``; for each batch size (rows) and
    target (columns): ``eta_ratio`` :math:`\eta^*_N/\eta^*_\infty`, ``plain_at_size``
    :math:`\mathrm{KL}(\pi_k\|\pi_{k+1})` (nats, the M-step's direction) and ``plain_forward``
    :math:`\mathrm{KL}(\pi_{k+1}\|\pi_k)` (nats, the direction of step 1) of the plain update; ``slopes``:
    central-difference derivatives :math:`g_\infty'(\eta^*_\infty)` (return units per return unit) of
    :func:`quadratic_eta_dual`, one per target (0 at the minimiser)."""

    targets: np.ndarray
    limits: list[QuadraticLimit]
    eta_ratio: np.ndarray
    plain_at_size: np.ndarray
    plain_forward: np.ndarray
    slopes: list[float]


def plain_limit_study(rng: np.random.Generator, n: int, epsilon: float, sizes, draws: int) -> PlainLimitStudy:
    r"""Draw ``draws`` targets :math:`t \sim \mathcal N(0, I_n)` from ``rng``, then for each batch size N of
    ``sizes`` and each target N rollouts :math:`\theta_i \sim \pi_k = \mathcal N(0, I_n)` with returns
    :math:`R_i = -|\theta_i - t|^2`, and run the plain (unbounded) update of :func:`jugglelib.ereps.update`
    with bound ``epsilon`` (nats) on them, against the continuous solution :func:`quadratic_limit` that it
    should tend to as N grows. It calls :mod:`jugglelib.ereps` on purpose: it measures the code's update.
    See :class:`PlainLimitStudy`."""
    targets = rng.standard_normal((draws, n))
    limits = [quadratic_limit(t, epsilon) for t in targets]
    eta_ratio = np.empty((len(sizes), draws))
    plain_at_size = np.empty((len(sizes), draws))
    plain_forward = np.empty((len(sizes), draws))
    for row, size in enumerate(sizes):
        for column, (target, limit) in enumerate(zip(targets, limits, strict=True)):
            thetas = rng.standard_normal((size, n))
            result = ereps.update(
                thetas,
                -np.sum((thetas - target) ** 2, axis=1),
                np.zeros(n),
                np.eye(n),
                epsilon,
                constrained=False,
            )
            eta_ratio[row, column] = result.eta / limit.eta
            plain_at_size[row, column] = result.kl
            # kl_terms(new, old) is KL(old || new): with the fit in the old policy's place it gives KL(fit || pi_k)
            plain_forward[row, column] = kl_terms(np.zeros(n), np.eye(n), result.mean, result.cov).kl()
    slopes = [
        _central_difference(lambda e, t=t: quadratic_eta_dual(e, t, epsilon), limit.eta)
        for t, limit in zip(targets, limits, strict=True)
    ]
    return PlainLimitStudy(targets, limits, eta_ratio, plain_at_size, plain_forward, slopes)


@dataclass(frozen=True)
class MomentProjection:
    r"""The continuous step 1 in one dimension, :math:`\pi_k = \mathcal N(0, 1)`, solved by quadrature, and
    the Gaussian :math:`\hat N = \mathcal N(` ``mean``, ``variance`` :math:`)` with the mean and variance of
    its solution :math:`\pi^* \propto \pi_k e^{R/\eta^*}` (the moment projection, what plain eREPS's
    weighted fit tends to as :math:`N\to\infty`).

    ``eta``: :math:`\eta^*` (return units); ``kl_star_to_k`` :math:`= \mathrm{KL}(\pi^*\|\pi_k) = \epsilon`
    (by construction of ``eta``); ``kl_star_to_fit`` :math:`= \mathrm{KL}(\pi^*\|\hat N) \ge 0` (by
    quadrature); ``kl_fit_to_k`` :math:`= \mathrm{KL}(\hat N\|\pi_k)` and ``kl_k_to_fit``
    :math:`= \mathrm{KL}(\pi_k\|\hat N)` (closed forms; all KLs in nats). Pythagoras for the M-projection
    says ``kl_fit_to_k = kl_star_to_k - kl_star_to_fit``.
    """

    eta: float
    mean: float
    variance: float
    kl_star_to_k: float
    kl_star_to_fit: float
    kl_fit_to_k: float
    kl_k_to_fit: float


def moment_projection(
    returns_of: Callable[[np.ndarray], np.ndarray],
    epsilon: float,
    half_width: float = 12.0,
    points: int = 48001,
) -> MomentProjection:
    r"""Solve the continuous step 1 for :math:`\pi_k = \mathcal N(0, 1)` and a return
    ``returns_of(theta)`` (vectorised, return units) on a uniform grid of ``points`` over
    :math:`[-` ``half_width``, ``half_width`` :math:`]` (rectangle rule, which for these smooth, rapidly
    decaying integrands is as accurate as the trapezoid rule), and return its moment projection
    (:class:`MomentProjection`).

    :math:`\eta^*` is the root of :math:`\mathrm{KL}(\pi^*_\eta\|\pi_k) = \epsilon`, by Brent's method on
    :math:`\log\eta` inside a bracket whose end signs are checked; ``ValueError`` when no :math:`\eta`
    in :math:`[e^{-30}, e^{30}]` reaches :math:`\epsilon` (e.g. a flat-topped return whose top has
    :math:`\pi_k`-probability above :math:`e^{-\epsilon}`).
    """
    theta, step = np.linspace(-half_width, half_width, points, retstep=True)
    log_k = -0.5 * theta**2 - 0.5 * math.log(2.0 * math.pi)
    returns = np.asarray(returns_of(theta), dtype=float)

    def log_star(eta: float) -> np.ndarray:
        tilted = log_k + returns / eta
        return tilted - float(special.logsumexp(tilted)) - math.log(step)

    def kl_star_to_k(eta: float) -> float:
        log_density = log_star(eta)
        return float(np.sum(np.exp(log_density) * (log_density - log_k)) * step)

    low, high = -1.0, 1.0
    while kl_star_to_k(math.exp(low)) <= epsilon:
        low -= 1.0
        if low < -30.0:
            raise ValueError(f"no eta reaches KL = {epsilon}: the return's top is too likely under pi_k")
    while kl_star_to_k(math.exp(high)) >= epsilon:
        high += 1.0
        if high > 30.0:
            raise ValueError(f"no eta brings KL down to {epsilon}")
    eta = math.exp(optimize.brentq(lambda x: kl_star_to_k(math.exp(x)) - epsilon, low, high, xtol=1e-13))
    log_density = log_star(eta)
    density = np.exp(log_density)
    mean = float(np.sum(density * theta) * step)
    variance = float(np.sum(density * (theta - mean) ** 2) * step)
    log_fit = -0.5 * (theta - mean) ** 2 / variance - 0.5 * math.log(2.0 * math.pi * variance)
    return MomentProjection(
        eta=eta,
        mean=mean,
        variance=variance,
        kl_star_to_k=kl_star_to_k(eta),
        kl_star_to_fit=float(np.sum(density * (log_density - log_fit)) * step),
        kl_fit_to_k=0.5 * (variance + mean**2 - 1.0 - math.log(variance)),
        kl_k_to_fit=0.5 * ((1.0 + mean**2) / variance - 1.0 + math.log(variance)),
    )


# ---------------------------------------------------------------------------------------------------
# Random problems, the ablation, pictures
# ---------------------------------------------------------------------------------------------------


def random_gaussian(rng: np.random.Generator, n: int, condition: float = 100.0):
    """A random mean (standard normal entries) and SPD covariance with the given condition number."""
    rotation, _ = np.linalg.qr(rng.standard_normal((n, n)))
    cov = (rotation * np.logspace(0.0, math.log10(condition), n)) @ rotation.T
    return rng.standard_normal(n), 0.5 * (cov + cov.T)


def random_problem(rng: np.random.Generator, n: int, count: int):
    """``(thetas, returns, mean, cov)``: pi_k = :func:`random_gaussian`, ``count`` rollouts drawn from it
    and smooth returns, minus the squared distance to a random target two old standard deviations away."""
    mean, cov = random_gaussian(rng, n)
    chol = np.linalg.cholesky(cov)
    thetas = mean + rng.standard_normal((count, n)) @ chol.T
    target = mean + 2.0 * chol @ rng.standard_normal(n)
    return thetas, -np.sum((thetas - target) ** 2, axis=1), mean, cov


RETURN_KINDS = ("smooth", "durations", "noise")


@dataclass(frozen=True)
class SlsqpComparison:
    r"""The closed-form M-step against SLSQP on random problems (:func:`closed_form_vs_slsqp`): the largest
    differences of the means (in old standard deviations) and covariances (in old variances), the largest
    weighted log-likelihood (nats) by which SLSQP beats the closed form (negative: it never does), the largest
    :math:`|\mathrm{KL} - \epsilon|` (nats, plain numpy) where the bound is active, and in how many of the
    problems it is (``active``)."""

    worst_mean: float
    worst_cov: float
    worst_gain: float
    worst_kl: float
    active: int


def closed_form_vs_slsqp(rng: np.random.Generator, sizes) -> SlsqpComparison:
    r"""For each ``(dimension, count)`` of ``sizes`` (``count`` ``None``: drawn from ``rng`` in
    :math:`[n + 2, 4n)`), draw a bound :math:`\epsilon \sim U(0.2, 2)` and a problem (:func:`random_problem`),
    weight it by :func:`jugglelib.ereps.solve_eta`, and compare the closed-form bounded M-step
    (:func:`jugglelib.ereps.solve_xi`) with a generic constrained solver
    (:func:`jugglelib.ereps_generic.slsqp_mstep`) and, where :math:`\xi^* > 0`, its KL recomputed with
    :func:`kl_terms` with :math:`\epsilon`. The draws come from ``rng`` in this order, problem by problem.
    See :class:`SlsqpComparison`."""
    worst_mean, worst_cov, worst_gain, worst_kl, active = 0.0, 0.0, -np.inf, 0.0, 0
    for dimension, count in sizes:
        count = count or int(rng.integers(dimension + 2, 4 * dimension))
        problem_epsilon = float(rng.uniform(0.2, 2.0))
        p_thetas, p_returns, p_mean, p_cov = random_problem(rng, dimension, count)
        p_weights = ereps.solve_eta(p_returns, problem_epsilon).weights
        closed = ereps.solve_xi(p_thetas, p_weights, p_mean, p_cov, problem_epsilon)
        ref_mean, ref_cov = ereps_generic.slsqp_mstep(p_thetas, p_weights, p_mean, p_cov, problem_epsilon)
        scale = np.sqrt(np.diag(p_cov))
        worst_mean = max(worst_mean, np.max(np.abs(closed.mean - ref_mean) / scale))
        worst_cov = max(worst_cov, np.max(np.abs(closed.cov - ref_cov) / np.outer(scale, scale)))
        worst_gain = max(
            worst_gain,
            ereps.weighted_log_likelihood(p_thetas, p_weights, ref_mean, ref_cov)
            - ereps.weighted_log_likelihood(p_thetas, p_weights, closed.mean, closed.cov),
        )
        if closed.xi > 0:
            active += 1
            # recomputed with plain numpy (solve, slogdet), not with the KL the root finder drove to eps
            kl_numpy = kl_terms(closed.mean, closed.cov, p_mean, p_cov).kl()
            worst_kl = max(worst_kl, abs(kl_numpy - problem_epsilon))
    return SlsqpComparison(float(worst_mean), float(worst_cov), float(worst_gain), float(worst_kl), active)


def ablation_returns(kind: str, thetas, rng: np.random.Generator) -> np.ndarray:
    r"""Returns of rollouts ``thetas`` (N, n) drawn from :math:`\mathcal N(0, I)`, of one of
    :data:`RETURN_KINDS`: ``smooth`` :math:`-|\theta - t|^2`; ``durations``, juggling-like seconds
    :math:`\min(10, \lfloor 12\exp(-0.05|\theta - t|^2)\rfloor)` with many ties; ``noise``, standard
    normal returns unrelated to :math:`\theta`. The target :math:`t \sim \mathcal N(0, I)` is drawn from ``rng``."""
    thetas = np.asarray(thetas, dtype=float)
    if kind not in RETURN_KINDS:
        raise ValueError(f"kind = {kind!r}; the limit is one of {RETURN_KINDS}")
    if kind == "noise":
        return rng.standard_normal(thetas.shape[0])
    distance = np.sum((thetas - rng.standard_normal(thetas.shape[1])) ** 2, axis=1)
    if kind == "smooth":
        return -distance
    return np.minimum(10.0, np.floor(12.0 * np.exp(-0.05 * distance)))


def update_kls(
    kind: str, n: int, count: int, epsilon: float, draws: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r"""``draws`` episodes of ``count`` rollouts from :math:`\pi_k = \mathcal N(0, I_n)` with returns of
    ``kind``: :math:`\mathrm{KL}(\pi_k\|\pi_{k+1})` of the plain eREPS fit and of the constrained update
    (nats), the constrained update's :math:`\xi^*`, and how many weights of the plain fit are positive.

    The plain fit's KL is ``inf`` where its covariance is not positive definite in double precision
    (no Cholesky factor). That is an exactly singular scatter when at most ``n`` weights are positive
    (:math:`\eta^* = 0` with at most ``n`` ties at the best return; the KL is then infinite), or a
    numerically singular one when all weights are positive but the smallest are so tiny that the
    scatter's smallest eigenvalues fall below rounding (the KL is then finite but beyond what double
    precision resolves)."""
    plain, constrained, xis = np.empty(draws), np.empty(draws), np.empty(draws)
    positive = np.empty(draws, dtype=int)
    mean, cov = np.zeros(n), np.eye(n)
    for draw in range(draws):
        thetas = rng.standard_normal((count, n))
        returns = ablation_returns(kind, thetas, rng)
        fit = ereps.update(thetas, returns, mean, cov, epsilon, constrained=False)
        plain[draw], positive[draw] = fit.kl, int(np.sum(fit.weights > 0.0))
        result = ereps.update(thetas, returns, mean, cov, epsilon)
        constrained[draw], xis[draw] = result.kl, result.xi
    return plain, constrained, xis, positive


def ellipse(mean, cov, radius: float = 1.0, points: int = 200) -> np.ndarray:
    """Points (points, 2) of the ``radius``-standard-deviation ellipse of a 2-D Gaussian (for plots)."""
    angle = np.linspace(0.0, 2.0 * math.pi, points)
    circle = np.stack([np.cos(angle), np.sin(angle)])
    return (np.asarray(mean, dtype=float)[:, None] + radius * np.linalg.cholesky(cov) @ circle).T


def step_size(mean_k, cov_k, mean, cov) -> tuple[float, float]:
    r"""How far an update moves: the largest mean step in old standard deviations,
    :math:`\max_j |\mu_j - \mu_{k,j}|/\sigma_{k,j}`, and the smallest ratio of new to old standard deviation
    over all directions, :math:`\sqrt{\lambda_{min}(\Sigma_k^{-1}\Sigma)}` (1 = no shrinking)."""
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    mean_k, cov_k = np.asarray(mean_k, dtype=float), np.asarray(cov_k, dtype=float)
    step = float(np.max(np.abs(mean - mean_k) / np.sqrt(np.diag(cov_k))))
    chol = np.linalg.cholesky(cov_k)
    whitened = np.linalg.solve(chol, np.linalg.solve(chol, cov).T)
    smallest = float(np.linalg.eigvalsh(0.5 * (whitened + whitened.T))[0])
    return step, math.sqrt(max(smallest, 0.0))


def printed_hermite_coefficients(q0, qd0, q1, qd1, duration) -> np.ndarray:
    r"""The spline coefficients as printed [ploeger2020, Sec. 4.1]: :math:`a_2 = 3(q_{i+1}-q_i)t_i^2 -
    (\dot q_{i+1} + 2\dot q_i)t_i`, :math:`a_3 = 2(q_i - q_{i+1})t_i^3 + (\dot q_{i+1}+\dot q_i)t_i^2`
    (multiplied by powers of :math:`t_i` where :func:`jugglelib.spline.hermite_coefficients` divides).
    Same broadcasting and layout (a0, a1, a2, a3) as that function."""
    q0, qd0, q1, qd1, t = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (q0, qd0, q1, qd1, duration))
    )
    a2 = 3.0 * (q1 - q0) * t**2 - (qd1 + 2.0 * qd0) * t
    a3 = 2.0 * (q0 - q1) * t**3 + (qd1 + qd0) * t**2
    return np.stack([q0, qd0, a2, a3], axis=-1)
