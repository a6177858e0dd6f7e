"""Notebook 02's check code (jugglelib.derivation), the step-1 primal solver and notebook 03's helpers.

Each derivation function is tested against an independent computation: jugglelib.ereps (written apart
from it), central differences, Monte Carlo, scipy, or an identity that must hold exactly.
"""

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy import special, stats

from jugglelib import derivation, ereps, ereps_generic, spline
from jugglelib.io import atomic_write_json, atomic_write_npz
from jugglelib.learning import RunFolder
from jugglelib.notebook import Checks, compare_runs, paper_vs_simulation, wilson_interval

finite = st.floats(-5.0, 5.0, allow_nan=False)


def problem(seed: int, n: int = 4, count: int = 12):
    thetas, returns, mean, cov = derivation.random_problem(np.random.default_rng(seed), n, count)
    return thetas, ereps.solve_eta(returns, 1.0).weights, mean, cov


# ---------------------------------------------------------------------------------------------------
# step 1: the printed eta dual
# ---------------------------------------------------------------------------------------------------


@given(
    st.lists(finite, min_size=3, max_size=12, unique=True),
    st.floats(-3.0, 3.0),
    st.floats(0.05, 3.0),
    st.floats(-2.0, 2.0),
)
def test_printed_dual_derivative_matches_central_differences(returns, offset, epsilon, log_eta):
    returns = np.array(returns)
    log_density = offset + np.linspace(-1.0, 1.0, len(returns))
    eta = math.exp(log_eta)
    h = 1e-6 * eta
    numeric = (
        derivation.printed_eta_dual(eta + h, returns, log_density, epsilon)
        - derivation.printed_eta_dual(eta - h, returns, log_density, epsilon)
    ) / (2 * h)
    assert numeric == pytest.approx(
        derivation.printed_eta_dual_derivative(eta, returns, log_density, epsilon), abs=1e-5
    )


def test_printed_dual_shifts_by_minus_n_eta_log_c_under_a_change_of_unit():
    rng = np.random.default_rng(0)
    mean, cov = derivation.random_gaussian(rng, 3)
    thetas = rng.multivariate_normal(mean, cov, size=10)
    returns = rng.standard_normal(10)
    for c in (0.1, 2.0, 57.3):
        scaled = stats.multivariate_normal(c * mean, c * c * cov).logpdf(c * thetas)
        plain = stats.multivariate_normal(mean, cov).logpdf(thetas)
        for eta in (0.3, 3.0):
            shift = derivation.printed_eta_dual(eta, returns, scaled, 1.0) - derivation.printed_eta_dual(
                eta, returns, plain, 1.0
            )
            assert shift == pytest.approx(-3 * eta * math.log(c), abs=1e-9)


@given(st.lists(finite, min_size=3, max_size=12, unique=True), st.floats(-8.0, 4.0), st.floats(0.1, 3.0))
def test_printed_minimiser_is_zero_infinite_or_a_root_as_the_end_slopes_say(returns, offset, epsilon):
    returns = np.array(returns)
    # the end slopes decide only for a best return that stands apart: near-ties (2e-309 against 0) act as ties
    assume(np.diff(np.sort(returns))[-1] > 1e-6 * np.ptp(returns))
    log_density = offset + np.cos(np.arange(len(returns)))
    eta = derivation.printed_eta_minimiser(returns, log_density, epsilon)
    best = int(np.argmax(returns))
    if epsilon + log_density[best] >= 0:
        assert eta == 0.0
    elif epsilon + special.logsumexp(log_density) <= 0:
        assert eta == math.inf
    else:
        assert 0 < eta < math.inf
        assert abs(derivation.printed_eta_dual_derivative(eta, returns, log_density, epsilon)) < 1e-9
        for other in (0.9 * eta, 1.1 * eta):  # a minimum, not only a stationary point
            assert derivation.printed_eta_dual(other, returns, log_density, epsilon) >= (
                derivation.printed_eta_dual(eta, returns, log_density, epsilon) - 1e-12
            )


def test_printed_minimiser_refuses_a_tie_at_the_best():
    with pytest.raises(ValueError, match="tie"):
        derivation.printed_eta_minimiser(np.array([1.0, 2.0, 2.0]), np.zeros(3), 1.0)


@settings(max_examples=30)
@given(st.integers(0, 10_000), st.floats(0.3, 2.5))
@example(seed=2162, epsilon=1.75)  # the softmax pass alone stalled here (a weight of 1e-3 left at 1e-17)
def test_step_one_weights_equal_the_generic_primal_optimum(seed, epsilon):
    returns = 3.0 * np.random.default_rng(seed).standard_normal(20)
    weights = ereps.solve_eta(returns, epsilon).weights
    assert np.max(np.abs(ereps_generic.slsqp_weights(returns, epsilon) - weights)) < 1e-5


@settings(max_examples=20)
@given(st.integers(0, 10_000), st.floats(0.3, 2.5))
def test_sample_eta_dual_and_its_generic_minimum_agree_with_ereps(seed, epsilon):
    returns = 3.0 * np.random.default_rng(seed).standard_normal(20)
    solution = ereps.solve_eta(returns, epsilon)
    for eta in (0.1, 1.0, 10.0):
        assert derivation.sample_eta_dual(eta, returns, epsilon) == pytest.approx(
            ereps.eta_dual(eta, returns, epsilon), rel=1e-12
        )
        assert derivation.sample_eta_dual(eta, returns, epsilon, average=False) == pytest.approx(
            ereps.eta_dual(eta, returns, epsilon) + eta * math.log(20), rel=1e-12
        )
    eta, value = derivation.generic_eta_minimum(returns, epsilon)
    assert eta == pytest.approx(solution.eta, rel=1e-5)
    assert value == pytest.approx(solution.weights @ returns, rel=1e-9, abs=1e-9)


def test_without_the_one_over_n_the_generic_minimiser_runs_to_its_lower_bound():
    returns = np.random.default_rng(0).standard_normal(25)
    eta, _ = derivation.generic_eta_minimum(returns, 2.0, average=False, log_eta_range=(-8.0, 4.0))
    assert eta < 1.001 * np.ptp(returns) * math.exp(-8.0)


# ---------------------------------------------------------------------------------------------------
# step 2: the Lagrangian, its gradients, the mixture reading
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_kl_terms_give_the_kl_of_ereps_and_the_corrected_bracket_is_twice_eps_minus_kl(seed):
    thetas, weights, mean, cov = problem(seed)
    new_mean, new_cov = ereps.constrained_fit(0.4, thetas, weights, mean, cov)
    terms = derivation.kl_terms(new_mean, new_cov, mean, cov)
    kl = ereps.kl_gaussian(mean, cov, new_mean, new_cov)
    assert terms.kl() == pytest.approx(kl, rel=1e-10)
    assert terms.bracket(1.5, derivation.CORRECT_SIGNS) == pytest.approx(2 * (1.5 - kl), rel=1e-10)
    assert terms.bracket(1.5, derivation.PRINTED_SIGNS) != pytest.approx(2 * (1.5 - kl), rel=1e-3)


@pytest.mark.parametrize("seed", range(3))
def test_corrected_lagrangian_is_likelihood_plus_xi_times_slack(seed):
    thetas, weights, mean, cov = problem(seed)
    new_mean, new_cov = ereps.constrained_fit(0.8, thetas, weights, mean, cov)
    expected = ereps.weighted_log_likelihood(thetas, weights, new_mean, new_cov) + 0.8 * (
        1.0 - ereps.kl_gaussian(mean, cov, new_mean, new_cov)
    )
    value = derivation.mstep_lagrangian(new_mean, new_cov, 0.8, thetas, weights, mean, cov, 1.0)
    assert value == pytest.approx(expected, rel=1e-10)
    assert value == pytest.approx(ereps.xi_dual(0.8, thetas, weights, mean, cov, 1.0), rel=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_paper_gradient_lines_match_central_differences_of_the_corrected_lagrangian(seed):
    thetas, weights, mean, cov = problem(seed)
    point_mean, point_cov = mean - 0.2, 0.8 * cov
    paper_mean, paper_cov = derivation.paper_gradients(point_mean, point_cov, 1.3, thetas, weights, mean, cov)
    numeric_mean, numeric_cov = derivation.lagrangian_gradients(
        point_mean, point_cov, 1.3, thetas, weights, mean, cov, 1.0
    )
    assert np.allclose(numeric_mean, paper_mean, atol=1e-6)
    assert np.allclose(2.0 * numeric_cov, paper_cov, atol=1e-6)


@pytest.mark.parametrize("xi", [0.0, 0.2, 3.0])
def test_the_closed_form_has_the_moments_of_the_mixture(xi):
    thetas, weights, mean, cov = problem(7)
    for a, b in zip(
        ereps.constrained_fit(xi, thetas, weights, mean, cov),
        derivation.mixture_moments(xi, thetas, weights, mean, cov),
        strict=True,
    ):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12)


def test_the_printed_xi_objective_is_twice_the_printed_lagrangian_plus_the_constant():
    thetas, weights, mean, cov = problem(3)
    fit = ereps.constrained_fit(0.5, thetas, weights, mean, cov)
    printed = derivation.mstep_lagrangian(
        *fit, 0.5, thetas, weights, mean, cov, 1.0, derivation.PRINTED_SIGNS
    )
    assert derivation.printed_xi_objective(0.5, thetas, weights, mean, cov, 1.0) == pytest.approx(
        2 * printed + 4 * math.log(2 * math.pi), rel=1e-12
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generic_xi_minimum_is_the_root_of_kl_equals_eps(seed):
    thetas, weights, mean, cov = problem(seed)
    xi, value = derivation.generic_xi_minimum(thetas, weights, mean, cov, 1.0)
    solution = ereps.solve_xi(thetas, weights, mean, cov, 1.0)
    assert xi == pytest.approx(solution.xi, rel=1e-6)
    assert value == pytest.approx(ereps.xi_dual(solution.xi, thetas, weights, mean, cov, 1.0), rel=1e-9)


def test_printed_xi_argmax_zero_interior_and_unbounded():
    grid = np.r_[0.0, np.logspace(-8, 6, 300)]

    def case(seed, n, count, epsilon):
        thetas, returns, mean, cov = derivation.random_problem(np.random.default_rng(seed), n, count)
        weights = ereps.solve_eta(returns, epsilon).weights
        return (thetas, weights, mean, cov, epsilon)

    assert derivation.printed_xi_argmax(*problem(1, n=5), 1.0, grid) == 0.0
    interior = case(17, 2, 20, 1.0)
    peak = derivation.printed_xi_argmax(*interior, grid)
    assert 0.0 < peak < ereps.solve_xi(*interior).xi
    slope = (
        derivation.printed_xi_objective(peak * (1 + 1e-5), *interior)
        - derivation.printed_xi_objective(peak * (1 - 1e-5), *interior)
    ) / (2e-5 * peak)
    assert abs(slope) < 1e-5
    # above xi* the update is feasible but over-constrained: KL below eps, a lower weighted likelihood
    above = case(14, 1, 11, 0.75)
    peak = derivation.printed_xi_argmax(*above, grid)
    best = ereps.solve_xi(*above)
    fit = ereps.constrained_fit(peak, *above[:4])
    assert 0.0 < best.xi < peak < math.inf
    assert ereps.kl_gaussian(above[2], above[3], *fit) < 0.75
    assert ereps.weighted_log_likelihood(above[0], above[1], *fit) < ereps.weighted_log_likelihood(
        above[0], above[1], best.mean, best.cov
    )
    assert derivation.printed_xi_argmax(*case(0, 1, 10, 1.5), grid) == math.inf


# ---------------------------------------------------------------------------------------------------
# the continuous problem of a quadratic return
# ---------------------------------------------------------------------------------------------------


def test_quadratic_limit_meets_the_bound_and_its_moments_match_monte_carlo():
    rng = np.random.default_rng(4)
    target = rng.standard_normal(3)
    limit = derivation.quadratic_limit(target, 1.0)
    assert limit.kl_forward == pytest.approx(1.0, abs=1e-12)
    assert limit.kl_reverse > limit.kl_forward
    # pi* = pi_k exp(R/eta) / Z by importance weighting of many draws from pi_k
    draws = rng.standard_normal((400_000, 3))
    returns = -np.sum((draws - target) ** 2, axis=1)
    weights = special.softmax(returns / limit.eta)
    mean = weights @ draws
    variance = np.mean(weights @ (draws - mean) ** 2)
    assert np.allclose(mean, limit.mean, atol=0.02)
    assert variance == pytest.approx(limit.variance, rel=0.03)
    # E[exp(R/eta)] in closed form against the sample mean
    closed = derivation.quadratic_eta_dual(limit.eta, target, 1.0) / limit.eta - 1.0
    assert closed == pytest.approx(math.log(np.mean(np.exp(returns / limit.eta))), abs=0.01)


@settings(max_examples=15, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(0.2, 2.0))
def test_moment_projection_of_a_quadratic_return_is_the_closed_form(target, epsilon):
    projection = derivation.moment_projection(lambda theta: -((theta - target) ** 2), epsilon)
    limit = derivation.quadratic_limit(np.array([target]), epsilon)
    assert projection.eta == pytest.approx(limit.eta, rel=1e-8)
    assert projection.mean == pytest.approx(float(limit.mean[0]), rel=1e-8, abs=1e-10)
    assert projection.variance == pytest.approx(limit.variance, rel=1e-8)
    # pi* is Gaussian: it is its own moment projection, and both directions match the closed form
    assert abs(projection.kl_star_to_fit) < 1e-9
    assert projection.kl_fit_to_k == pytest.approx(epsilon, rel=1e-8)
    assert projection.kl_k_to_fit == pytest.approx(limit.kl_reverse, rel=1e-8)


@settings(max_examples=15, deadline=None)
@given(st.floats(1.0, 10.0), st.floats(-2.0, 2.0), st.floats(0.5, 4.0), st.floats(0.2, 2.0))
def test_moment_projection_obeys_pythagoras_for_a_bump_return(height, centre, sharpness, epsilon):
    projection = derivation.moment_projection(
        lambda theta: height * np.exp(-sharpness * (theta - centre) ** 2), epsilon
    )
    assert projection.kl_star_to_k == pytest.approx(epsilon, abs=1e-9)
    assert projection.kl_star_to_fit > -1e-12
    assert projection.kl_fit_to_k + projection.kl_star_to_fit == pytest.approx(epsilon, abs=1e-9)
    assert projection.kl_fit_to_k <= epsilon + 1e-9


def test_moment_projection_refuses_a_return_whose_top_is_too_likely():
    # R = 1 on theta > -1: KL(pi* || pi_k) -> -log P(theta > -1) = 0.17 < 1 as eta -> 0
    with pytest.raises(ValueError, match="no eta"):
        derivation.moment_projection(lambda theta: (theta > -1.0).astype(float), 1.0)


# ---------------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------------


def test_printed_spline_coefficients_equal_the_corrected_ones_only_for_a_one_second_segment():
    ends = (np.array([0.1, -0.2]), np.array([0.5, 0.0]), np.array([0.4, 0.3]), np.array([-0.2, 1.0]))
    assert np.allclose(
        derivation.printed_hermite_coefficients(*ends, 1.0), spline.hermite_coefficients(*ends, 1.0)
    )
    printed = derivation.printed_hermite_coefficients(*ends, 0.1)
    q, qd, _ = spline.evaluate(printed, 0.1)
    assert np.max(np.abs(q - ends[2])) > 0.1


def test_step_size_of_no_step_and_of_a_shrink():
    mean, cov = np.zeros(3), np.diag([1.0, 4.0, 9.0])
    assert derivation.step_size(mean, cov, mean, cov) == pytest.approx((0.0, 1.0))
    step, shrink = derivation.step_size(mean, cov, mean + [0.0, 2.0, 0.0], 0.25 * cov)
    assert step == pytest.approx(1.0) and shrink == pytest.approx(0.5)


def test_update_kls_bound_holds_and_plain_overshoots_at_the_paper_size():
    plain, bounded, xis, positive = derivation.update_kls("smooth", 21, 25, 2.0, 5, np.random.default_rng(0))
    assert np.all(bounded <= 2.0) and np.all(plain > 2.0) and np.all(xis > 0) and np.all(positive == 25)
    with pytest.raises(ValueError, match="kind"):
        derivation.ablation_returns("juggling", np.zeros((3, 2)), np.random.default_rng(0))


def test_checks_record_refuse_duplicates_and_fail_at_the_end(capsys):
    checks = Checks()
    assert checks("a", True, "detail") and not checks("b", False)
    assert "[ok] a: detail" in capsys.readouterr().out
    with pytest.raises(ValueError, match="twice"):
        checks("a", True)
    with pytest.raises(AssertionError, match="1 of 2 checks failed"):
        checks.assert_all()


def test_wilson_interval_contains_the_rate_and_narrows_with_trials():
    low, high = wilson_interval(58, 60)
    assert low < 58 / 60 < high <= 1.0
    assert wilson_interval(580, 600)[1] - wilson_interval(580, 600)[0] < high - low


def write_run(folder, returns_by_episode):
    """A run folder's completed episodes: each episode's rollouts and a learner state after it."""
    run = RunFolder(folder)
    for k, returns in enumerate(returns_by_episode):
        atomic_write_npz(run.episode_file(k), thetas=np.zeros((len(returns), 2)), returns=returns)
        atomic_write_json(run.learner_file(k), {})


def test_compare_runs_finds_the_first_differing_episode(tmp_path):
    write_run(tmp_path / "a", [np.ones(3), np.full(3, 2.0), np.full(3, 3.0)])
    write_run(tmp_path / "b", [np.ones(3), np.nextafter(np.full(3, 2.0), 3.0), np.full(3, 3.5)])
    comparison = compare_runs(tmp_path / "a", tmp_path / "b")
    assert comparison.identical == (True, False, False) and comparison.first_difference == 1
    assert "episode 1 is byte-identical" in comparison.describe()
    assert compare_runs(tmp_path / "a", tmp_path / "a").first_difference is None
    write_run(tmp_path / "c", [np.ones(4)])
    with pytest.raises(ValueError, match="same batch size"):
        compare_runs(tmp_path / "a", tmp_path / "c")


def test_paper_vs_simulation_reads_the_committed_results():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    table = paper_vs_simulation(root / "data" / "results", root / "data" / "policies" / "hand_tuned.json")
    lines = table.strip().splitlines()
    assert len(lines) == 2 + 7 and all(line.count(" | ") == 3 for line in lines[:1] + lines[2:])
    assert "25 of 25" in table and "56 min" in table


# ---------------------------------------------------------------------------------------------------
# the studies behind notebook 02's long cells (Sections 2.1, 3.4 and 4.1)
# ---------------------------------------------------------------------------------------------------


def test_eta_dual_study_agrees_with_an_independent_solution():
    returns = np.random.default_rng(3).normal(size=15)
    study = derivation.eta_dual_study(returns, 1.0, scale=100.0, offset=-3.0)
    eta = study.solution.eta
    # the grid's middle point is eta* itself, where KL(w || u) = eps; the KL falls along the grid
    assert study.etas[40] == pytest.approx(eta, rel=1e-12)
    assert study.sample_kl[40] == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.diff(study.sample_kl) < 0) and study.derivative_error < 1e-7
    # weights w_eta = softmax(R / eta), computed here with scipy, are the primal optimum
    assert np.max(np.abs(special.softmax(returns / eta) - study.primal)) < 1e-6
    assert study.primal_value == pytest.approx(study.primal @ returns)
    assert study.generic_eta == pytest.approx(eta, rel=1e-6) and abs(study.duality_gap) < 1e-6
    # min g equals g(eta*) written out by hand
    by_hand = eta + eta * math.log(np.mean(np.exp(returns / eta)))
    assert study.generic_value == pytest.approx(by_hand, abs=1e-9)
    # an affine change of the returns scales eta* and leaves the weights
    assert (
        study.rescaled_eta == pytest.approx(100.0 * eta, rel=1e-6) and study.rescaled_weight_difference < 1e-6
    )
    # without the 1/N: increasing, minimiser at the search range's lower end exp(-12) (max R - min R)
    assert np.all(study.without_mean > 0)
    assert study.lowest_end == pytest.approx(np.ptp(returns) * math.exp(-12.0))
    assert study.lowest_eta < 1.001 * study.lowest_end and study.lowest_max_weight > 0.99
    assert np.allclose(study.weights_by_eta.sum(axis=1), 1.0)
    # the plotted temperatures reach both limits: greedy (one rollout) and uniform (all 15)
    ess = 1.0 / np.sum(study.weights_by_eta**2, axis=1)
    assert ess[0] == pytest.approx(1.0, abs=0.01) and ess[-1] == pytest.approx(15.0, abs=0.1)


def test_xi_dual_study_agrees_with_the_root_finder():
    thetas, weights, mean, cov = problem(2, n=3, count=10)
    solution = ereps.solve_xi(thetas, weights, mean, cov, 1.0)
    assert solution.xi > 0
    study = derivation.xi_dual_study(thetas, weights, mean, cov, 1.0, solution.xi)
    assert np.all(np.diff(study.kl_of_xi) < 0) and max(study.derivative_errors) < 1e-6
    assert study.generic_xi == pytest.approx(solution.xi, rel=1e-6)
    assert study.generic_kl == pytest.approx(1.0, abs=1e-6)
    assert study.h_star <= study.h_zoom.min() + 1e-12
    # h(xi) / xi -> eps, and h(xi*) = the Lagrangian at the closed form (plain numpy)
    assert study.far[-1] == pytest.approx(1.0, abs=1e-6)
    moments = derivation.mixture_moments(solution.xi, thetas, weights, mean, cov)
    lagrangian = derivation.mstep_lagrangian(*moments, solution.xi, thetas, weights, mean, cov, 1.0)
    assert study.h_star == pytest.approx(lagrangian, abs=1e-9)
    assert len(study.printed_values) == len(study.plot_xi) and study.plot_xi[0] == 0.0  # the plain fit shown
    plain = derivation.printed_xi_objective(0.0, thetas, weights, mean, cov, 1.0)
    assert study.printed_values[0] == plain


def test_printed_xi_landing_is_the_best_grid_point():
    thetas, weights, mean, cov = problem(4, n=3, count=10)
    grid = np.r_[0.0, np.logspace(-3, 3, 40)]
    landing = derivation.printed_xi_landing(thetas, weights, mean, cov, 1.0, grid)
    values = [derivation.printed_xi_objective(x, thetas, weights, mean, cov, 1.0) for x in grid]
    assert landing.xi == grid[int(np.argmax(values))]
    assert landing.falls == all(b < a for a, b in zip(values[:-1], values[1:], strict=True))
    fit = ereps.constrained_fit(landing.xi, thetas, weights, mean, cov)
    assert landing.kl == pytest.approx(derivation.kl_terms(*fit, mean, cov).kl(), rel=1e-9)
    assert landing.kl_star <= 1.0 + 1e-9 and landing.xi_star >= 0.0


def test_printed_xi_case_interior_peak_is_a_local_maximum():
    case = derivation.printed_xi_case(np.random.default_rng(17), 2, 20, 1.0)
    assert 0 < case.peak < math.inf and abs(case.slope) < 1e-5
    thetas, returns, mean, cov = derivation.random_problem(np.random.default_rng(17), 2, 20)
    problem = (thetas, ereps.solve_eta(returns, 1.0).weights, mean, cov, 1.0)
    at_peak = derivation.printed_xi_objective(case.peak, *problem)
    for factor in (0.9, 1.1):
        assert derivation.printed_xi_objective(case.peak * factor, *problem) < at_peak
    fit = ereps.constrained_fit(case.peak, *problem[:4])
    assert case.kl_peak == pytest.approx(derivation.kl_terms(*fit, mean, cov).kl(), rel=1e-9)
    assert case.likelihood_peak == pytest.approx(derivation.weighted_log_likelihood(thetas, problem[1], *fit))
    assert "weighted log-likelihood" in case.summary(likelihood=True)
    assert "weighted log-likelihood" not in case.summary()


def test_printed_xi_case_rises_for_ever_when_n_is_below_eps():
    case = derivation.printed_xi_case(np.random.default_rng(0), 1, 10, 1.5)
    assert case.peak == math.inf and math.isnan(case.slope) and math.isnan(case.kl_peak)
    assert case.xi_star > 0 and case.kl_star == pytest.approx(1.5, abs=1e-6)
    assert "slope" not in case.summary()


def test_log_density_in_unit_subtracts_n_log_c():
    rng = np.random.default_rng(1)
    mean, cov = derivation.random_gaussian(rng, 3)
    thetas = rng.normal(size=(5, 3))
    plain = stats.multivariate_normal(mean, cov).logpdf(thetas)
    for c in (0.1, 2.0, 180 / math.pi):
        assert np.allclose(derivation.log_density_in_unit(thetas, mean, cov, c), plain - 3 * math.log(c))


def test_printed_eta_units_minimisers_are_stationary_and_unit_dependent():
    rng = np.random.default_rng(5)
    mean, cov = np.zeros(2), np.diag([0.04, 0.09])
    thetas = rng.multivariate_normal(mean, cov, size=25)
    returns = 10.0 * np.exp(-np.sum((thetas - 0.2) ** 2, axis=1) / 0.05)
    units = np.array([1.0, 3.0, 6.0, 180 / math.pi])
    study = derivation.printed_eta_units(thetas, returns, mean, cov, 1.0, units)
    assert study.shift == pytest.approx(-2 * 0.7 * math.log(3.0), abs=1e-12)
    assert study.correct.kl == pytest.approx(1.0, abs=1e-9)
    for c, eta, kl in zip(study.interior, study.interior_eta, study.interior_kl, strict=True):
        density = derivation.log_density_in_unit(thetas, mean, cov, c)
        slope = (
            derivation.printed_eta_dual(eta * (1 + 1e-6), returns, density, 1.0)
            - derivation.printed_eta_dual(eta * (1 - 1e-6), returns, density, 1.0)
        ) / (2e-6 * eta)
        assert abs(slope) < 1e-5
        weights = special.softmax(returns / eta)
        assert kl == pytest.approx(float(np.sum(weights * np.log(len(weights) * weights))), abs=1e-9)
    assert study.printed_eta[1] == study.interior_eta[0] and study.printed_eta[2] == study.interior_eta[1]
    assert study.degenerate == {"rad": study.printed_eta[0], "deg": study.printed_eta[3]}
    # radians: greedy (eta -> 0), degrees: uniform weights (eta -> inf, KL 0)
    assert (
        study.degenerate["rad"] == 0.0 and study.degenerate["deg"] == math.inf and study.printed_kl[3] == 0.0
    )


def test_matching_signs_finds_only_the_corrected_signs_and_any_planted_vector():
    thetas, weights, mean, cov = problem(6, n=3, count=10)
    fit = ereps.constrained_fit(0.5, thetas, weights, mean, cov)
    terms = derivation.kl_terms(*fit, mean, cov)
    target = 2.0 * (0.8 - ereps.kl_gaussian(mean, cov, *fit))
    assert derivation.matching_signs(terms, target, 0.8) == [derivation.CORRECT_SIGNS]
    # a target built from the printed signs by hand is matched by them
    printed = 2.0 * 0.8 + float(np.dot(derivation.PRINTED_SIGNS, terms.as_vector()))
    assert derivation.PRINTED_SIGNS in derivation.matching_signs(terms, printed, 0.8)


def test_printed_sign_errors_lists_the_differing_terms():
    wrong = derivation.printed_sign_errors()
    index = [derivation.SIGN_TERMS.index(term) for term in wrong]
    assert [i for i in range(4) if derivation.CORRECT_SIGNS[i] != derivation.PRINTED_SIGNS[i]] == index
    assert len(wrong) == 3


def test_gradient_line_errors_against_an_analytic_mean_gradient():
    thetas, weights, mean, cov = problem(8, n=3, count=10)
    point_mean, point_cov, xi = mean + 0.2, 1.5 * cov, 0.4
    mean_error, cov_error, printed_error = derivation.gradient_line_errors(
        point_mean, point_cov, xi, thetas, weights, mean, cov, 1.0
    )
    assert mean_error < 1e-6 and cov_error < 1e-6 and printed_error > 1e-3
    # the mean gradient of the corrected Lagrangian by hand: Sigma^-1 (sum_i w_i theta_i + xi mu_k - (1 + xi) mu)
    by_hand = np.linalg.solve(point_cov, weights @ thetas + xi * mean - (1 + xi) * point_mean)
    paper_mean, _ = derivation.paper_gradients(point_mean, point_cov, xi, thetas, weights, mean, cov)
    assert np.allclose(paper_mean, by_hand, atol=1e-12)


def test_closed_form_residuals_are_small_at_the_closed_form_only():
    thetas, weights, mean, cov = problem(9, n=3, count=10)
    stationarity, mixture_error = derivation.closed_form_residuals(
        thetas, weights, mean, cov, 1.0, xis=(0.5, 2.0)
    )
    assert stationarity < 1e-6 and mixture_error < 1e-12
    # a point off the closed form has a clearly non-zero gradient (so the residual measures something)
    fit_mean, fit_cov = ereps.constrained_fit(0.5, thetas, weights, mean, cov)
    off = derivation.lagrangian_gradients(fit_mean + 0.1, fit_cov, 0.5, thetas, weights, mean, cov, 1.0)
    assert np.max(np.abs(off[0])) > 1e-3


def test_plain_limit_study_replays_its_draws_and_matches_the_closed_form():
    sizes = (20, 80)
    study = derivation.plain_limit_study(np.random.default_rng(4), 3, 1.0, sizes, 2)
    assert study.eta_ratio.shape == study.plain_at_size.shape == study.plain_forward.shape == (2, 2)
    assert max(abs(s) for s in study.slopes) < 1e-6
    # replay the draws in the same order and redo one update by hand
    rng = np.random.default_rng(4)
    targets = rng.standard_normal((2, 3))
    assert np.array_equal(targets, study.targets)
    rng.standard_normal((20, 3))
    thetas = rng.standard_normal((20, 3))  # batch size 20, second target
    returns = -np.sum((thetas - targets[1]) ** 2, axis=1)
    result = ereps.update(thetas, returns, np.zeros(3), np.eye(3), 1.0, constrained=False)
    assert study.eta_ratio[0, 1] == result.eta / derivation.quadratic_limit(targets[1], 1.0).eta
    # KL(pi_k || fit) and KL(fit || pi_k) of the plain fit, from its weighted moments (plain numpy)
    mean = result.weights @ thetas
    cov = (thetas - mean).T @ ((thetas - mean) * result.weights[:, None])
    assert study.plain_at_size[0, 1] == pytest.approx(
        derivation.kl_terms(mean, cov, np.zeros(3), np.eye(3)).kl()
    )
    assert study.plain_forward[0, 1] == pytest.approx(
        derivation.kl_terms(np.zeros(3), np.eye(3), mean, cov).kl()
    )


def test_closed_form_vs_slsqp_counts_the_problems_whose_plain_fit_breaks_the_bound():
    sizes = [(3, None), (2, 8), (4, None)]
    comparison = derivation.closed_form_vs_slsqp(np.random.default_rng(2), sizes)
    assert comparison.worst_mean < 1e-5 and comparison.worst_cov < 1e-5
    assert comparison.worst_gain < 1e-9 and comparison.worst_kl < 1e-9
    # replay the draws: the bound is active exactly where the plain weighted fit exceeds it
    rng, active = np.random.default_rng(2), 0
    for dimension, count in sizes:
        count = count or int(rng.integers(dimension + 2, 4 * dimension))
        epsilon = float(rng.uniform(0.2, 2.0))
        thetas, returns, mean, cov = derivation.random_problem(rng, dimension, count)
        weights = ereps.solve_eta(returns, epsilon).weights
        plain_mean = weights @ thetas
        plain_cov = (thetas - plain_mean).T @ ((thetas - plain_mean) * weights[:, None])
        active += derivation.kl_terms(plain_mean, plain_cov, mean, cov).kl() > epsilon
    assert comparison.active == active
