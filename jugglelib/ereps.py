r"""Episodic REPS with a reverse-KL constrained M-step: the learner of the juggling paper [ploeger2020, Sec. 4.2].

This docstring states the method; the code below follows it top to bottom, one heading per step (the
old policy, the eta dual, the weights, the xi dual, the constrained M-step, the update), each function
with its equation. The ask/tell learners that call it are in :mod:`jugglelib.asktell`.
Sources (keys of docs/references.md): [ploeger2020, Sec. 4.2 and Appendix A], episodic REPS [peters2010]
[deisenroth2013], the closed-form KL-bounded M-step [abdolmaleki2017]; the paper points to the eREPS code
of [hanyas-rl].

Setting
=======
The policy is a Gaussian over the reduced parameter vector, :math:`\pi_k = \mathcal N(\mu_k, \Sigma_k)`
(``n = 21`` via-point parameters for the juggling policy; radians, rad/s and seconds, see
:mod:`jugglelib.policy`). Each episode draws ``N`` parameter vectors :math:`\theta_i \sim \pi_k`
(``N = 25`` in the paper), runs one rollout with each and records its return :math:`R_i` (seconds of
juggling; any unit works, returns are **maximised**). One update maps :math:`(\theta_i, R_i, \mu_k,
\Sigma_k, \epsilon)` to :math:`\pi_{k+1}` in two steps, both bounded by the same :math:`\epsilon` (nats;
the paper uses 2).

Step 1: sample weights (the eta dual)
-------------------------------------
The samples represent :math:`\pi_k` by the uniform distribution :math:`u_i = 1/N` over them. eREPS finds
the reweighting :math:`q` that maximises the expected return :math:`\sum_i q_i R_i` subject to
:math:`\mathrm{KL}(q \| u) \le \epsilon` and :math:`\sum_i q_i = 1`. Its solution is

.. math:: w_i = \frac{\exp(R_i/\eta^*)}{\sum_j \exp(R_j/\eta^*)},

where :math:`\eta^* > 0` (same unit as the returns) minimises the convex dual

.. math:: g(\eta) = \eta\epsilon + \eta \log \Big(\frac1N \sum_{i=1}^N \exp(R_i/\eta)\Big).

Its derivative is :math:`g'(\eta) = \epsilon - \mathrm{KL}(w_\eta \| u)` and
:math:`g''(\eta) = \mathrm{Var}_{w_\eta}(R)/\eta^3 \ge 0`, so :math:`\mathrm{KL}(w_\eta\|u)` falls
monotonically from :math:`\log(N/k)` (``k`` samples tied at the best return) as :math:`\eta \to 0` to 0
as :math:`\eta \to \infty`. :func:`solve_eta` therefore solves the optimality condition
:math:`\mathrm{KL}(w_\eta\|u) = \epsilon` with a bracketed root finder (Brent, on :math:`\log\eta`, after
shifting the returns by their maximum and dividing by their range, so the result does not depend on
the unit or offset of the returns). When :math:`\log(N/k) \le \epsilon` (all returns equal, ``k = N``;
or a tie at the best return) no minimiser exists: :math:`g` decreases towards :math:`\eta \to 0`. The
limit is returned: weights uniform over the tied set, ``eta = 0``, sample KL :math:`\log(N/k)`.

Step 2: the constrained M-step (the xi dual)
--------------------------------------------
The new policy is the weighted maximum-likelihood fit, constrained to stay close to the old one:

.. math:: \max_{\mu,\Sigma} \sum_i w_i \log \mathcal N(\theta_i \mid \mu, \Sigma)
          \quad \text{s.t.} \quad \mathrm{KL}(\pi_k \,\|\, \mathcal N(\mu, \Sigma)) \le \epsilon,

with the Gaussian KL (computed through Cholesky factors, never inverses or determinants)

.. math:: \mathrm{KL}(\mathcal N_0 \| \mathcal N_1) = \tfrac12\big[\mathrm{tr}(\Sigma_1^{-1}\Sigma_0)
          + (\mu_1-\mu_0)^T\Sigma_1^{-1}(\mu_1-\mu_0) - n + \log|\Sigma_1| - \log|\Sigma_0|\big].

For a multiplier :math:`\xi \ge 0` the Lagrangian is maximised in closed form by

.. math:: \mu(\xi) = \frac{\xi\mu_k + \mu_s}{1+\xi}, \qquad
          \Sigma(\xi) = \frac{S_s(\mu(\xi)) + \xi\Sigma_k + \xi\, d d^T}{1+\xi},

with :math:`\mu_s = \sum_i w_i\theta_i`, :math:`d = \mu(\xi) - \mu_k` and the weighted scatter
:math:`S_s(\mu) = \sum_i w_i(\theta_i-\mu)(\theta_i-\mu)^T` taken about the **new** mean. The dual
:math:`h(\xi)` (the Lagrangian at that maximiser) is convex with :math:`h'(\xi) = \epsilon -
\mathrm{KL}(\pi_k\|\pi(\xi))`, so :math:`\mathrm{KL}(\pi_k\|\pi(\xi))` decreases monotonically in
:math:`\xi`. :func:`solve_xi` returns :math:`\xi^* = 0` when the unconstrained fit already satisfies the
bound, and otherwise the root of :math:`\mathrm{KL}(\pi_k\|\pi(\xi)) = \epsilon` (Brent on
:math:`\log\xi`, after bracketing). When the weighted scatter is singular (at most ``n`` positive weights:
``N <= n``, or :math:`\eta^* = 0` with at most ``n`` ties at the best return) the unconstrained fit is a
degenerate Gaussian on the weighted samples' affine hull, which :math:`\pi_k` gives probability 0, so
:math:`\mathrm{KL}(\xi = 0) = +\infty`; for every
:math:`\xi > 0`, :math:`\Sigma(\xi)` is positive definite because :math:`\Sigma_k` is, so the root exists
and the result is always a proper Gaussian.

Numerics
--------
* Both multipliers are found by Brent's method on :math:`\log\eta` and :math:`\log\xi` inside a
  proven bracket, with tolerances at machine precision and the result taken on the feasible side, so
  both KLs end within about :math:`10^{-13}` of :math:`\epsilon` and never above it. The eta bracket
  is explicit: at :math:`\eta = \delta/800` (:math:`\delta` the gap between the best and second-best
  scaled return) the non-tied weights are exactly 0, and at :math:`\eta = 2/\epsilon` the KL is at most
  :math:`\epsilon/2` (:math:`\log(N w_i) \le (\max R - \min R)/\eta`).
* The M-step is solved in coordinates whitened by the old policy, :math:`z = L_k^{-1}(\theta - \mu_k)`
  (the fit is affine-equivariant and the KL affine-invariant), so an ill-conditioned :math:`\Sigma_k`
  does not degrade the root finding. The new Cholesky factor is :math:`L_{k+1} = L_k L_z`, a product of
  lower-triangular factors: the learners propagate it instead of re-factorising :math:`\Sigma_{k+1}`,
  so even a covariance that has shrunk past double precision (many updates without a reward signal)
  remains a valid Gaussian to sample from.
* All KLs, log-likelihoods and log-determinants use Cholesky factors and triangular solves; no matrix
  is inverted and no determinant is formed.

Typos of the paper fixed here ([ploeger2020, Sec. 4.2 and Appendix A]; keys: docs/references.md)
====================================================================================================
* The eta dual's sum is the sample average :math:`\frac1N\sum_i \exp(R_i/\eta)` over samples drawn from
  :math:`\pi_k`; the printed factor :math:`\pi_k(\theta_i)` would make :math:`\eta^*` depend on the
  units of :math:`\theta`.
* The covariance update divides by :math:`1+\xi^*`, not :math:`1+\eta^*`.
* :math:`S_s` is taken about the new mean :math:`\mu_{k+1}` (as printed; this is what the Lagrangian
  gives), not about :math:`\mu_s`.
* The KL's log term is the log of the ratio of determinants, :math:`\log(|\Sigma_{k+1}|/|\Sigma_k|)`.
* :math:`\xi^*` **minimises** :math:`h(\xi)` over :math:`\xi \ge 0`; the printed argmax is unbounded
  (:math:`h(\xi) \sim \xi\epsilon` as :math:`\xi \to \infty`). At the optimum either :math:`\xi^* = 0` or
  :math:`\mathrm{KL}(\pi_k\|\pi_{k+1}) = \epsilon`.

Units: :math:`\eta` has the unit of the returns (seconds); :math:`\xi` is dimensionless; :math:`\epsilon`
and all KL divergences are in nats. ``notebooks/02_ereps_derivation.py`` derives every formula above and
checks it numerically.

Code map
========
* The old policy :math:`\pi_k` with its Cholesky factor, and the Gaussian KL: :class:`_OldPolicy`,
  :func:`kl_gaussian`.
* Step 1, the eta dual: :func:`eta_dual`, :func:`eta_dual_derivative`.
* Step 1, the weights: :func:`reps_weights`, :func:`kl_to_uniform`, :func:`effective_sample_size`,
  :func:`solve_eta` (returns an :class:`EtaSolution`).
* Step 2, the xi dual: :func:`weighted_fit`, :func:`constrained_fit`, :func:`weighted_log_likelihood`,
  :func:`xi_dual`.
* Step 2, the constrained M-step: :func:`solve_xi` (returns a :class:`XiSolution`).
* The update, both steps: :func:`update` (returns an immutable :class:`UpdateResult`).
* Input checks: :mod:`jugglelib.validate`. The same steps solved by generic optimisers, to check these
  closed forms against: :mod:`jugglelib.ereps_generic`. The learners: :mod:`jugglelib.asktell`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg, optimize

from jugglelib import validate
from jugglelib.blas import single_threaded
from jugglelib.validate import cholesky_or_none

__all__ = [
    "EtaSolution",
    "UpdateResult",
    "XiSolution",
    "constrained_fit",
    "effective_sample_size",
    "eta_dual",
    "eta_dual_derivative",
    "kl_gaussian",
    "kl_to_uniform",
    "reps_weights",
    "solve_eta",
    "solve_xi",
    "update",
    "weighted_fit",
    "weighted_log_likelihood",
    "xi_dual",
]

# Brent's method on log(eta) and log(xi): absolute tolerance in the log, i.e. a relative one in eta/xi.
_XTOL = 1e-14
_RTOL = 4.0 * np.finfo(float).eps
_MAXITER = 500
# Below exp(-800) a weight is exactly 0.0 in double precision: the bracket end "all mass on the ties".
_UNDERFLOW = 800.0
# Stand-in for an infinite KL inside the root finder (Brent needs finite values).
_BIG = 1e300


# ---------------------------------------------------------------------------------------------------
# Inputs: every public function checks its arguments (jugglelib.validate) and never modifies them
# ---------------------------------------------------------------------------------------------------


def _epsilon(epsilon: Any) -> float:
    return validate.positive(epsilon, "epsilon", unit="nats")


def _returns(returns: Any, count: int | None = None) -> np.ndarray:
    return validate.float_array(returns, "returns", shape=(count,))


def _thetas(thetas: Any, n: int | None) -> np.ndarray:
    return validate.float_array(thetas, "thetas", shape=(None, n))


def _problem(thetas: Any, weights: Any, mean: Any, cov: Any) -> tuple[np.ndarray, np.ndarray, _OldPolicy]:
    """Checked samples (N, n), weights (N,) and the old policy of an M-step problem."""
    old = _OldPolicy.of(*validate.gaussian(mean, cov))
    thetas = _thetas(thetas, old.mean.shape[0])
    return thetas, validate.probabilities(weights, "weights", count=thetas.shape[0]), old


def _symmetrised(matrix: np.ndarray) -> np.ndarray:
    return 0.5 * (matrix + matrix.T)


def _freeze(instance: Any, names: tuple[str, ...]) -> None:
    """Replace the named array fields of a frozen dataclass by read-only float copies (None stays None)."""
    for name in names:
        value = getattr(instance, name)
        if value is not None:
            array = np.array(value, dtype=float, copy=True)
            array.setflags(write=False)
            object.__setattr__(instance, name, array)


def _root_feasible(f, low: float, high: float) -> float:
    """Root of a decreasing ``f`` with f(low) > 0 >= f(high), returned on the side where f <= 0."""
    root = optimize.brentq(f, low, high, xtol=_XTOL, rtol=_RTOL, maxiter=_MAXITER)
    step = _XTOL * max(1.0, abs(root))
    while f(root) > 0.0 and root < high:
        root = min(root + step, high)
        step *= 2.0
    return root


# ---------------------------------------------------------------------------------------------------
# The old policy pi_k and the Gaussian KL
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _OldPolicy:
    r"""The old policy :math:`\pi_k = \mathcal N(\mu_k, \Sigma_k)` with its lower Cholesky factor
    :math:`L_k` and :math:`\log|\Sigma_k| = 2\sum_j \log L_{k,jj}`, for repeated KL evaluations."""

    mean: np.ndarray
    cov: np.ndarray
    chol: np.ndarray
    logdet: float

    @classmethod
    def of(cls, mean: np.ndarray, cov: np.ndarray, chol: np.ndarray) -> _OldPolicy:
        return cls(mean, cov, chol, 2.0 * float(np.sum(np.log(np.diag(chol)))))


def _kl_from(old: _OldPolicy, mean: np.ndarray, cov: np.ndarray) -> float:
    """KL(pi_k || N(mean, cov)); +inf when cov is not positive definite or the KL overflows."""
    chol = cholesky_or_none(cov)
    return math.inf if chol is None else _kl_from_factor(old, mean, chol)


def _kl_from_factor(old: _OldPolicy, mean: np.ndarray, chol: np.ndarray) -> float:
    r""":math:`\mathrm{KL}(\pi_k \| \mathcal N(\mu, LL^T)) = \frac12[\|L^{-1}L_k\|_F^2
    + \|L^{-1}(\mu - \mu_k)\|^2 - n + \log|LL^T| - \log|\Sigma_k|]` for a lower factor ``chol`` = L;
    +inf on overflow."""
    with np.errstate(over="ignore", invalid="ignore"):
        whitened_chol = linalg.solve_triangular(chol, old.chol, lower=True, check_finite=False)
        whitened_step = linalg.solve_triangular(chol, mean - old.mean, lower=True, check_finite=False)
        logdet = 2.0 * float(np.sum(np.log(np.diag(chol))))
        kl = 0.5 * (
            float(np.sum(whitened_chol**2))
            + float(whitened_step @ whitened_step)
            - mean.shape[0]
            + logdet
            - old.logdet
        )
    return max(kl, 0.0) if math.isfinite(kl) else math.inf


@single_threaded
def kl_gaussian(mean0: Any, cov0: Any, mean1: Any, cov1: Any, *, cov0_chol: Any = None) -> float:
    r""":math:`\mathrm{KL}(\mathcal N(\mu_0,\Sigma_0) \| \mathcal N(\mu_1,\Sigma_1))` in nats, via Cholesky solves.

    ``cov0`` must be positive definite (or None with its lower Cholesky factor ``cov0_chol`` given);
    a singular (positive semi-definite) ``cov1`` gives ``inf``.
    """
    old = _OldPolicy.of(*validate.gaussian(mean0, cov0, cov0_chol, names=("mean0", "cov0")))
    mean1 = validate.float_array(mean1, "mean1", shape=old.mean.shape)
    cov1 = validate.float_array(cov1, "cov1", shape=old.cov.shape)
    return _kl_from(old, mean1, _symmetrised(cov1))


# ---------------------------------------------------------------------------------------------------
# Step 1: the eta dual
# ---------------------------------------------------------------------------------------------------


def _scaled_returns(returns: np.ndarray, eta: float) -> np.ndarray:
    """``a = (R - max R)/eta`` (so max a = 0); entries beyond the float range become -inf (weight 0)."""
    with np.errstate(over="ignore"):
        return (returns - returns.max()) / eta


def _softmax_kl(scaled: np.ndarray) -> tuple[np.ndarray, float, float]:
    """For ``a = (R - max R)/eta`` (so max a = 0): weights softmax(a), KL(w || uniform), log mean exp(a)."""
    exps = np.exp(scaled)
    total = float(exps.sum())  # >= 1: the best sample contributes exp(0)
    weights = exps / total
    log_mean_exp = math.log(total) - math.log(scaled.shape[0])
    positive = weights > 0.0  # 0 * log 0 = 0, also where a = -inf
    kl = float(weights[positive] @ scaled[positive]) - log_mean_exp
    return weights, max(kl, 0.0), log_mean_exp


def _eta(eta: Any) -> float:
    return validate.positive(eta, "eta", unit="the unit of the returns")


def eta_dual(eta: float, returns: Any, epsilon: float) -> float:
    r"""The eta dual :math:`g(\eta) = \eta\epsilon + \eta\log(\frac1N\sum_i \exp(R_i/\eta))` (return units).

    Evaluated stably as :math:`\eta\epsilon + \max R + \eta\log\frac1N\sum_i\exp((R_i - \max R)/\eta)`.
    """
    eta, epsilon = _eta(eta), _epsilon(epsilon)
    returns = _returns(returns)
    best = float(returns.max())
    _, _, log_mean_exp = _softmax_kl(_scaled_returns(returns, eta))
    return eta * epsilon + best + eta * log_mean_exp


def eta_dual_derivative(eta: float, returns: Any, epsilon: float) -> float:
    r""":math:`g'(\eta) = \epsilon - \mathrm{KL}(w_\eta \| u)` (dimensionless), with :math:`w_\eta` the weights at eta."""
    eta, epsilon = _eta(eta), _epsilon(epsilon)
    returns = _returns(returns)
    _, kl, _ = _softmax_kl(_scaled_returns(returns, eta))
    return epsilon - kl


# ---------------------------------------------------------------------------------------------------
# Step 1: the sample weights (the minimiser of the eta dual)
# ---------------------------------------------------------------------------------------------------


def reps_weights(returns: Any, eta: float) -> np.ndarray:
    r"""Weights :math:`w_i = \exp(R_i/\eta) / \sum_j \exp(R_j/\eta)` (sum to 1).

    ``eta = 0`` gives the limit :math:`\eta \to 0^+`: uniform weights over the samples tied at the best return.
    """
    returns = _returns(returns)
    if validate.is_number(eta) and eta == 0.0:
        tied = returns == returns.max()
        return tied / float(tied.sum())
    return _softmax_kl(_scaled_returns(returns, _eta(eta)))[0]


def kl_to_uniform(weights: Any) -> float:
    r""":math:`\mathrm{KL}(w \| u) = \sum_i w_i \log(N w_i)` in nats (terms with :math:`w_i = 0` contribute 0)."""
    weights = validate.probabilities(weights, "weights")
    positive = weights[weights > 0.0]
    return max(float(positive @ np.log(weights.shape[0] * positive)), 0.0)


def effective_sample_size(weights: Any) -> float:
    r"""Kish's effective sample size :math:`1/\sum_i w_i^2` (between 1 and N)."""
    weights = validate.probabilities(weights, "weights")
    return 1.0 / float(weights @ weights)


@dataclass(frozen=True, eq=False)
class EtaSolution:
    """Solution of the eta dual: ``eta`` (return units; 0 at the no-minimiser boundary), ``weights``
    (read-only, sum to 1), ``kl`` = KL(weights || uniform) in nats, ``boundary`` (no minimiser exists)."""

    eta: float
    weights: np.ndarray
    kl: float
    boundary: bool

    def __post_init__(self) -> None:
        _freeze(self, ("weights",))


def _solve_eta(returns: np.ndarray, epsilon: float) -> EtaSolution:
    r""":math:`\eta^*`: the root of :math:`\mathrm{KL}(w_\eta \| u) = \epsilon` on :math:`\log\eta` (Brent,
    in the bracket of the module docstring, on the returns scaled to [-1, 0]); the :math:`\eta \to 0`
    limit when :math:`\log(N/k) \le \epsilon`."""
    unit = 1.0
    if not math.isfinite(float(returns.max()) - float(returns.min())):  # a range beyond the float limit
        unit = float(np.max(np.abs(returns)))
        returns = returns / unit
    best = float(returns.max())
    spread = best - float(returns.min())
    tied = returns == best
    if spread == 0.0:
        return _eta_boundary(tied)
    # Shift by the best return and divide by the range: z in [-1, 0], max z = 0 exactly at the ties.
    z = (returns - best) / spread
    gap = float(-z[~tied].max())  # distance from the best to the second-best return, in (0, 1]

    def excess_kl(log_eta: float) -> float:
        return _softmax_kl(_scaled_returns(z, math.exp(log_eta)))[1] - epsilon

    # At eta = gap/800 the non-tied weights underflow to 0: KL = log(N/k), its supremum. At
    # eta = 2/epsilon, KL <= max_i log(N w_i) <= (max z - min z)/eta = epsilon/2 < epsilon.
    low = math.log(gap) - math.log(_UNDERFLOW)
    high = max(math.log(2.0 / epsilon), low + 1.0)
    if excess_kl(low) <= 0.0:  # log(N/k) <= epsilon: no minimiser
        return _eta_boundary(tied)
    log_eta = _root_feasible(excess_kl, low, high)
    eta_scaled = math.exp(log_eta)
    weights, kl, _ = _softmax_kl(_scaled_returns(z, eta_scaled))
    return EtaSolution(eta=unit * (spread * eta_scaled), weights=weights, kl=kl, boundary=False)


def _eta_boundary(tied: np.ndarray) -> EtaSolution:
    count, ties = tied.shape[0], int(tied.sum())
    return EtaSolution(eta=0.0, weights=tied / float(ties), kl=math.log(count / ties), boundary=True)


def solve_eta(returns: Any, epsilon: float) -> EtaSolution:
    r"""Minimise the eta dual: the :math:`\eta^* > 0` with :math:`\mathrm{KL}(w_{\eta^*} \| u) = \epsilon`.

    Exact to root-finder precision (:math:`|\mathrm{KL} - \epsilon| \lesssim 10^{-13}`, never above
    :math:`\epsilon`) and independent of the unit and offset of the returns, as long as the gap between
    the best and the second-best return exceeds about 1e-300 of their range (below that eta* is a
    subnormal number with few significant bits, and the KL is met to about 1e-9). When no minimiser exists
    (:math:`\log(N/k) \le \epsilon` with ``k`` samples tied at the best return, e.g. all returns equal),
    returns the :math:`\eta \to 0^+` limit: ``eta = 0``, weights uniform over the ``k`` tied samples.

    >>> solution = solve_eta([1.0, 2.0, 3.0, 4.0, 10.0], epsilon=0.5)
    >>> round(kl_to_uniform(solution.weights), 9)  # the bound is met
    0.5
    >>> int(solution.weights.argmax())  # the best rollout weighs most
    4
    >>> tied = solve_eta([10.0, 10.0, 10.0, 1.0], epsilon=2.0)  # log(4/3) <= 2: no minimiser
    >>> float(tied.eta), tied.weights.round(3).tolist()
    (0.0, [0.333, 0.333, 0.333, 0.0])
    """
    return _solve_eta(_returns(returns), _epsilon(epsilon))


# ---------------------------------------------------------------------------------------------------
# Step 2: the xi dual (the M-step Lagrangian and its maximiser for a given xi)
# ---------------------------------------------------------------------------------------------------


def _scatter(thetas: np.ndarray, weights: np.ndarray, about: np.ndarray) -> np.ndarray:
    """Weighted scatter S(about) = sum_i w_i (theta_i - about)(theta_i - about)^T, exactly symmetric."""
    centred = thetas - about
    return _symmetrised((centred * weights[:, None]).T @ centred)


def _lagrangian_maximiser(xi: float, thetas: np.ndarray, weights: np.ndarray, old: _OldPolicy):
    r""":math:`\mu(\xi) = (\xi\mu_k + \mu_s)/(1+\xi)`, :math:`\Sigma(\xi) = (S_s(\mu(\xi)) + \xi\Sigma_k
    + \xi dd^T)/(1+\xi)` with :math:`d = \mu(\xi) - \mu_k`; at :math:`\xi = 0` the plain weighted fit."""
    mean_s = weights @ thetas
    mean = (xi * old.mean + mean_s) / (1.0 + xi)
    scatter = _scatter(thetas, weights, mean)
    if xi == 0.0:
        return mean, scatter
    step = mean - old.mean
    # (S + xi Sigma_k + xi d d^T)/(1 + xi), written so that a large xi cannot overflow.
    pull = xi / (1.0 + xi)
    cov = scatter / (1.0 + xi) + pull * (old.cov + np.outer(step, step))
    return mean, _symmetrised(cov)


def _xi(xi: Any) -> float:
    return validate.number(xi, "xi", minimum=0.0)


def weighted_fit(thetas: Any, weights: Any) -> tuple[np.ndarray, np.ndarray]:
    r"""Unconstrained weighted ML fit (plain eREPS): :math:`\mu_s = \sum_i w_i\theta_i`,
    :math:`S_s = \sum_i w_i(\theta_i-\mu_s)(\theta_i-\mu_s)^T` (singular when fewer than n+1 weights are > 0)."""
    thetas = _thetas(thetas, None)
    weights = validate.probabilities(weights, "weights", count=thetas.shape[0])
    mean = weights @ thetas
    return mean, _scatter(thetas, weights, mean)


def constrained_fit(
    xi: float, thetas: Any, weights: Any, mean: Any, cov: Any
) -> tuple[np.ndarray, np.ndarray]:
    r"""Maximiser of the M-step Lagrangian for a given :math:`\xi \ge 0`:
    :math:`\mu(\xi) = (\xi\mu_k + \mu_s)/(1+\xi)`,
    :math:`\Sigma(\xi) = (S_s(\mu(\xi)) + \xi\Sigma_k + \xi dd^T)/(1+\xi)`, :math:`d = \mu(\xi) - \mu_k`."""
    thetas, weights, old = _problem(thetas, weights, mean, cov)
    return _lagrangian_maximiser(_xi(xi), thetas, weights, old)


def _log_likelihood(thetas: np.ndarray, weights: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> float:
    r""":math:`\sum_i w_i \log\mathcal N(\theta_i|\mu,\Sigma) = -\frac12[n\log 2\pi + \log|\Sigma|
    + \sum_i w_i \|L^{-1}(\theta_i-\mu)\|^2]`; +inf for a singular :math:`\Sigma`."""
    chol = cholesky_or_none(cov)
    if chol is None:
        return math.inf  # a degenerate Gaussian on the samples' affine hull: unbounded likelihood
    with np.errstate(over="ignore"):
        whitened = linalg.solve_triangular(chol, (thetas - mean).T, lower=True, check_finite=False)
        logdet = 2.0 * float(np.sum(np.log(np.diag(chol))))
        n = mean.shape[0]
        value = -0.5 * (n * math.log(2.0 * math.pi) + logdet + float(np.sum(whitened**2, axis=0) @ weights))
    return value


def weighted_log_likelihood(thetas: Any, weights: Any, mean: Any, cov: Any) -> float:
    r""":math:`\sum_i w_i \log\mathcal N(\theta_i \mid \mu, \Sigma)` in nats (``inf`` for a singular ``cov``)."""
    mean = validate.float_array(mean, "mean", shape=(None,))
    cov = validate.float_array(cov, "cov", shape=(mean.shape[0],) * 2)
    thetas = _thetas(thetas, mean.shape[0])
    weights = validate.probabilities(weights, "weights", count=thetas.shape[0])
    return _log_likelihood(thetas, weights, mean, _symmetrised(cov))


def _xi_dual(xi, thetas, weights, old: _OldPolicy, epsilon) -> float:
    r""":math:`h(\xi) = \sum_i w_i\log\mathcal N(\theta_i|\mu(\xi),\Sigma(\xi)) + \xi(\epsilon -
    \mathrm{KL}(\pi_k\|\pi(\xi)))`."""
    mean, cov = _lagrangian_maximiser(xi, thetas, weights, old)
    likelihood = _log_likelihood(thetas, weights, mean, cov)
    if xi == 0.0:
        return likelihood
    return likelihood + xi * (epsilon - _kl_from(old, mean, cov))


def xi_dual(xi: float, thetas: Any, weights: Any, mean: Any, cov: Any, epsilon: float) -> float:
    r"""The M-step dual :math:`h(\xi) = \sum_i w_i\log\mathcal N(\theta_i|\mu(\xi),\Sigma(\xi))
    + \xi(\epsilon - \mathrm{KL}(\pi_k\|\pi(\xi)))` (nats), convex in :math:`\xi`, with
    :math:`h'(\xi) = \epsilon - \mathrm{KL}(\pi_k\|\pi(\xi))`. ``inf`` at ``xi = 0`` when :math:`S_s` is singular."""
    thetas, weights, old = _problem(thetas, weights, mean, cov)
    return _xi_dual(_xi(xi), thetas, weights, old, _epsilon(epsilon))


# ---------------------------------------------------------------------------------------------------
# Step 2: the constrained M-step (the minimiser of the xi dual)
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class XiSolution:
    """Solution of the constrained M-step: ``xi`` (>= 0), new ``mean`` and ``cov``, ``kl`` =
    KL(pi_k || pi_{k+1}) in nats (= epsilon when xi > 0) and ``chol``, the lower Cholesky factor of
    ``cov`` (``L_k`` times the factor found in the whitened coordinates; None for a singular plain fit).
    Arrays are read-only."""

    xi: float
    mean: np.ndarray
    cov: np.ndarray
    kl: float
    chol: np.ndarray | None = None

    def __post_init__(self) -> None:
        _freeze(self, ("mean", "cov", "chol"))


def _whiten(thetas: np.ndarray, old: _OldPolicy) -> tuple[np.ndarray, _OldPolicy]:
    """Samples in the coordinates where pi_k = N(0, I): z_i = L_k^{-1}(theta_i - mu_k).

    The M-step is affine-equivariant and the KL affine-invariant, so solving it there and mapping back
    gives the same update, with the conditioning of Sigma_k removed from the root finding.
    """
    n = old.mean.shape[0]
    white = linalg.solve_triangular(old.chol, (thetas - old.mean).T, lower=True, check_finite=False)
    identity = np.eye(n)
    return white.T, _OldPolicy(np.zeros(n), identity, identity, 0.0)


def _solve_xi(thetas, weights, old: _OldPolicy, epsilon: float) -> XiSolution:
    r""":math:`\xi^* = \arg\min_{\xi\ge0} h(\xi)`: 0 when :math:`\mathrm{KL}(\pi_k\|\pi(0)) \le \epsilon`,
    else the root of :math:`\mathrm{KL}(\pi_k\|\pi(\xi)) = \epsilon` on :math:`\log\xi` (bracketed by
    factors of 10, then Brent), solved in whitened coordinates :math:`z` and mapped back:
    :math:`\mu = \mu_k + L_k\mu_z`, :math:`L = L_k L_z`."""
    white, unit = _whiten(thetas, old)

    def kl_at(xi: float) -> float:
        return _kl_from(unit, *_lagrangian_maximiser(xi, white, weights, unit))

    def solution(xi: float) -> XiSolution:
        mean_white, cov_white = _lagrangian_maximiser(xi, white, weights, unit)
        chol_white = cholesky_or_none(cov_white)
        if chol_white is None:  # only reachable when xi = 0 was accepted, which needs a PD fit
            raise RuntimeError(f"the M-step covariance at xi = {xi!r} is not positive definite")
        kl = _kl_from_factor(unit, mean_white, chol_white)
        mean = old.mean + old.chol @ mean_white
        # lower times lower is lower with a positive diagonal: a valid factor even if cov is near-singular
        chol = old.chol @ chol_white
        return XiSolution(xi=xi, mean=mean, cov=_symmetrised(chol @ chol.T), kl=kl, chol=chol)

    if kl_at(0.0) <= epsilon:  # the unconstrained fit already satisfies the bound
        return solution(0.0)
    # Bracket the root of the decreasing KL(xi) - epsilon by factors of 10 from xi = 1.
    factor, low, high = 10.0, 1.0, 1.0
    if kl_at(1.0) > epsilon:
        while kl_at(high) > epsilon:
            low, high = high, high * factor
            if high > 1e200:
                raise RuntimeError(
                    "xi bracket exceeded 1e200; the old policy's KL does not fall below epsilon"
                )
    else:
        while kl_at(low) <= epsilon:
            low, high = low / factor, low
            if low < 1e-300:  # KL(0) exceeds epsilon by less than rounding: xi* is 0 to machine precision
                return solution(high)

    def excess_kl(log_xi: float) -> float:
        return min(kl_at(math.exp(log_xi)), _BIG) - epsilon

    return solution(math.exp(_root_feasible(excess_kl, math.log(low), math.log(high))))


@single_threaded
def solve_xi(thetas: Any, weights: Any, mean: Any, cov: Any, epsilon: float) -> XiSolution:
    r""":math:`\xi^* = \arg\min_{\xi \ge 0} h(\xi)`: 0 when the unconstrained fit has
    :math:`\mathrm{KL}(\pi_k\|\cdot) \le \epsilon`, else the root of :math:`\mathrm{KL}(\pi_k\|\pi(\xi)) = \epsilon`
    (never above epsilon, within about 1e-13 of it). Well defined for a singular weighted scatter."""
    thetas, weights, old = _problem(thetas, weights, mean, cov)
    return _solve_xi(thetas, weights, old, _epsilon(epsilon))


# ---------------------------------------------------------------------------------------------------
# The update: step 1, then step 2
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """One eREPS update. Arrays are read-only copies.

    ``mean`` (n,), ``cov`` (n, n): the new policy pi_{k+1} (cov symmetric positive definite for the
    constrained update); ``weights`` (N,): the sample weights (sum to 1); ``eta``: the weight temperature
    (return units, 0 at the no-minimiser boundary); ``xi``: the M-step multiplier (>= 0; 0 for the
    unconstrained fit); ``kl``: KL(pi_k || pi_{k+1}) in nats (<= epsilon when constrained);
    ``kl_weights``: KL(weights || uniform) in nats (= epsilon unless at the boundary); ``chol``: the
    lower Cholesky factor of ``cov`` (None only for a singular unconstrained fit). The learners keep
    ``chol`` rather than re-factorising ``cov``, so a nearly singular covariance stays a valid Gaussian.
    """

    mean: np.ndarray
    cov: np.ndarray
    weights: np.ndarray
    eta: float
    xi: float
    kl: float
    kl_weights: float
    chol: np.ndarray | None = None

    def __post_init__(self) -> None:
        _freeze(self, ("mean", "cov", "weights", "chol"))
        for name in ("eta", "xi", "kl", "kl_weights"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def ess(self) -> float:
        """Effective sample size 1/sum(w^2) of the weights."""
        return 1.0 / float(self.weights @ self.weights)


@single_threaded
def update(
    theta: Any,
    returns: Any,
    mean: Any,
    cov: Any,
    epsilon: float,
    *,
    constrained: bool = True,
    cov_chol: Any = None,
) -> UpdateResult:
    r"""One eREPS update from rollouts ``theta`` (N, n) with ``returns`` (N,) (maximised) under
    :math:`\pi_k = \mathcal N(` ``mean``, ``cov`` :math:`)` and KL bound ``epsilon`` (nats):

    .. math:: w = \mathrm{softmax}(R/\eta^*), \qquad
              \pi_{k+1} = \mathcal N(\mu(\xi^*), \Sigma(\xi^*)).

    Step 1 solves the eta dual (:func:`solve_eta`); step 2 the reverse-KL constrained fit
    (:func:`solve_xi`), or with ``constrained=False`` the plain weighted ML fit of the original eREPS
    (:func:`weighted_fit`; its KL is not bounded and its covariance may be singular). Instead of
    ``cov`` (pass None) the lower Cholesky factor ``cov_chol`` may be given; the learners do, so that
    a nearly singular covariance is never re-factorised. Inputs are never modified.
    """
    old = _OldPolicy.of(*validate.gaussian(mean, cov, cov_chol))
    thetas = _thetas(theta, old.mean.shape[0])
    returns = _returns(returns, thetas.shape[0])
    epsilon = _epsilon(epsilon)
    weights = _solve_eta(returns, epsilon)
    if constrained:
        fit = _solve_xi(thetas, weights.weights, old, epsilon)
    else:
        new_mean, new_cov = _lagrangian_maximiser(0.0, thetas, weights.weights, old)
        new_chol = cholesky_or_none(new_cov)
        kl = math.inf if new_chol is None else _kl_from_factor(old, new_mean, new_chol)
        fit = XiSolution(xi=0.0, mean=new_mean, cov=new_cov, kl=kl, chol=new_chol)
    return UpdateResult(
        mean=fit.mean,
        cov=fit.cov,
        weights=weights.weights,
        eta=weights.eta,
        xi=fit.xi,
        kl=fit.kl,
        kl_weights=weights.kl,
        chol=fit.chol,
    )
