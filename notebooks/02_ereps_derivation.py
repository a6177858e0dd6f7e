# ---
# jupyter:
#   jupytext:
#     cell_metadata_filter: -all
#     formats: py:percent
#     notebook_metadata_filter: kernelspec,jupytext,-all
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.6
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # eREPS with a reverse-KL bounded M-step: derivation, checks, and the paper's typos
#
# The juggling robot of [ploeger2020] learns with episodic Relative Entropy Policy Search (eREPS,
# [peters2010; deisenroth2013]) whose policy fit is bounded by
# $\mathrm{KL}(\pi_k\|\pi_{k+1}) \le \epsilon$ [abdolmaleki2017]. This notebook derives every formula
# that `jugglelib.ereps` implements, from the paper's continuous problem down to the code, and checks
# each step by computation. Where the paper's printed formulas differ from the derivation, the difference
# is shown to matter numerically (Section 4 lists them all).
#
# **How to read it.** Markdown cells derive; code cells check. Every check is recorded with its measured
# values (`[ok]` or `[FAIL]`), and the last cell fails the notebook if any check failed. The check code lives
# in `jugglelib.derivation` and `jugglelib.ereps_generic` (the same problems handed to scipy's generic SLSQP
# solver). The duals, the Lagrangian, the KL terms and the mixture moments of `jugglelib.derivation` are
# written independently of `jugglelib.ereps`, with plain `solve`/`slogdet`; its printed-objective, ablation
# and study helpers (which return the numbers a cell checks) call `jugglelib.ereps` on purpose (they evaluate
# the paper's printed objective at the code's closed form, run the code's update, and measure the code's
# solutions). A few checks test an identity, a solver's tolerance or reproducibility rather than a claim;
# their names say so ("an identity", "tolerance", "reproducibility"), and transcriptions and values that hold
# by construction are printed, not checked. In test mode (`JUGGLELIB_TEST_MODE=1`, the test suite) the random
# studies use fewer draws: Section 2.3 (whose draws Section 5.1 reuses) 10 instead of 40 targets per batch
# size; Section 3.5 6 + 1 instead of 40 + 3 random problems and 100,000 instead of 400,000 Monte Carlo
# samples; Section 5 60 instead of 2,000 draws per kind of return. Everything else is the same in both modes.

# %%
# %matplotlib inline
import math

import matplotlib.pyplot as plt
import numpy as np
from scipy import special, stats

from jugglelib import derivation, ereps, ereps_generic
from jugglelib.asktell import EREPS
from jugglelib.learning import RunFolder
from jugglelib.notebook import Checks, choose, repository_root
from jugglelib.policy import JugglingPolicy

ROOT = repository_root()
RUN = RunFolder(ROOT / "data" / "results" / "learn")  # the committed learning run of seed 0
expert = JugglingPolicy.load(ROOT / "data" / "policies" / "expert.json")
episode_1 = np.load(RUN.episode_file(0))
checks = Checks()

# %% [markdown]
# ## 0. Why bound the fit?
#
# In each episode the robot runs $N = 25$ rollouts of a Gaussian policy over $n = 21$ via-point
# parameters. eREPS turns their returns into weights (Section 2) and fits the next Gaussian to the
# weighted rollouts. A Gaussian in 21 dimensions has $21 + 21\cdot 22/2 = 252$ free numbers, fitted to 25
# weighted rollouts. How many of them count is measured by the effective sample size $1/\sum_iw_i^2$
# [kish1965], which obeys, by Jensen's inequality ($\log$ is concave),
#
# $$\log\Big(N\sum_iw_i^2\Big) = \log\mathbb E_w[Nw] \ge \mathbb E_w[\log(Nw)] = \mathrm{KL}(w\|u)
#   \quad\Longrightarrow\quad \frac1{\sum_iw_i^2} \le N e^{-\mathrm{KL}(w\|u)},$$
#
# with equality exactly when the weights are uniform on the rollouts they do not set to 0. The bound
# $\epsilon$ of step 1 caps $\mathrm{KL}(w\|u)$ from **above**, so this limits the effective sample size only
# where the bound is **active**, $\mathrm{KL}(w\|u) = \epsilon$: then it is at most $Ne^{-\epsilon} =
# 25\,e^{-2} \approx 3.4$, and the weights concentrate on one to three rollouts (effective sample size 1.73
# to 3.11 in the first nine episodes of the committed run, printed below: in five of them one dominant
# rollout carries 0.64 to 0.75 of the weight, in three (episodes 1, 5 and 9) two rollouts carry about 0.45
# each, and in episode 8 three rollouts at the 10 s cap carry 0.328 each: three ties, $\log(25/3) = 2.12 >
# \epsilon$, so the bound is still active). When $k \ge 4$
# rollouts tie at the best return, which is the rule once the robot juggles the full 10 s, the bound is slack
# (Section 2.2): the weights are uniform over the $k$ ties, $\mathrm{KL}(w\|u) = \log(N/k) < \epsilon$ and the
# effective sample size is $k$, up to 22 of 25 in the committed run (Section 6). Either way the plain weighted
# maximum-likelihood fit is a poor estimate of 252 numbers. With one to three effective rollouts it collapses
# onto them: the covariance shrinks by orders of magnitude in the directions they happen not to spread along,
# and the mean jumps towards them. With $k \le n = 21$ tied rollouts its covariance is exactly singular
# (Section 5).
#
# On a robot that is the failure the paper's bound is there to prevent [ploeger2020, Sec. 4.2]: after one
# such update the next 25 rollouts barely explore (premature convergence: the learner is stuck before it
# has learned), and the new mean is a pattern nobody has tried, set by one or two noisy successes. Every
# trajectory is still checked against the joint limits before it moves the arm (`jugglelib.safety`), but
# the learner spends real hours of a real arm on patterns that the data do not support. The bound
# $\mathrm{KL}(\pi_k\|\pi_{k+1}) \le \epsilon$ keeps the new Gaussian where the old one's samples still
# have reasonable probability.
#
# Here is the first update of the committed learning run of seed 0 (`data/results/learn`), both ways:

# %%
for name, constrained in (("plain weighted fit", False), ("bounded fit (eREPS)", True)):
    result = ereps.update(
        episode_1["thetas"], episode_1["returns"], expert.mean, expert.cov, 2.0, constrained=constrained
    )
    step, shrink = derivation.step_size(expert.mean, expert.cov, result.mean, result.cov)
    print(
        f"{name:20s}: KL(pi_k || pi_k+1) = {result.kl:8.2f} nats, mean moves up to {step:.2f} old std, "
        f"std shrinks to {shrink:.3f} of the old one in its narrowest direction"
    )
for episode in (1, 20):  # the effective sample size against its bound N exp(-KL(w || u))
    returns_of_episode = np.load(RUN.episode_file(episode - 1))["returns"]
    weights_of_episode = ereps.solve_eta(returns_of_episode, 2.0)
    print(
        f"episode {episode:2d}: {int(np.sum(returns_of_episode >= 10.0)):2d} rollouts at the 10 s cap, "
        f"KL(w || u) = {weights_of_episode.kl:.4f} nats, effective sample size "
        f"{ereps.effective_sample_size(weights_of_episode.weights):.2f} <= N exp(-KL) = "
        f"{25 * math.exp(-weights_of_episode.kl):.2f} (N exp(-eps) = {25 * math.exp(-2.0):.2f})"
    )
first_nine = [  # the episodes before four rollouts reach the cap: the bound of step 1 is active in all
    ereps.solve_eta(np.load(RUN.episode_file(k))["returns"], 2.0).weights for k in range(9)
]
print("episodes 1-9: effective sample size", [round(ereps.effective_sample_size(w), 2) for w in first_nine])
print("              largest weight        ", [round(float(w.max()), 2) for w in first_nine])

# %% [markdown]
# ## 1. Notation: the paper and the code
#
# | paper [ploeger2020] | meaning | unit | code |
# |---|---|---|---|
# | $n$ | number of policy parameters (21 for the juggling policy) | | `thetas.shape[1]` |
# | $N$ | rollouts per episode (25); the paper's sums run over $i = 0..N$ or $1..N$, here $i = 1..N$ | | `thetas.shape[0]` |
# | $\boldsymbol\theta_i$ | parameters of rollout $i$, drawn from $\pi_k$ | rad, s | `thetas[i]` |
# | $R(\boldsymbol\theta_i)$, $R_i$ | its return: seconds of juggling, capped at 10 s | s | `returns[i]` |
# | $\pi_k = \mathcal N(\boldsymbol\mu_k, \boldsymbol\Sigma_k)$ | policy of episode $k$ | | `mean`, `cov` (or `cov_chol`) |
# | $\epsilon$ | KL bound of both steps (2) | nats | `epsilon` |
# | $\eta$, $\eta^*$ | multiplier of step 1, the weights' temperature | s | `ereps.solve_eta(returns, epsilon).eta` |
# | $w_i$ | sample weights, $\sum_i w_i = 1$ | | `.weights` |
# | (unnamed) $g(\eta)$ | the dual of step 1 | s | `ereps.eta_dual` |
# | $\boldsymbol\mu_s$ | weighted mean $\sum_i w_i\boldsymbol\theta_i$ | | `weights @ thetas` |
# | $\boldsymbol\Sigma_s$ | weighted scatter about the **new** mean $\boldsymbol\mu_{k+1}$ | | inside `ereps.constrained_fit` |
# | $\xi$, $\xi^*$ | multiplier of step 2 | | `ereps.solve_xi(...).xi` |
# | (unnamed) $h(\xi)$ | the dual of step 2 | nats | `ereps.xi_dual` |
# | $\boldsymbol\mu_{k+1}, \boldsymbol\Sigma_{k+1}$ | the new policy | | `ereps.update(...).mean`, `.cov` |
# | $d_{\mathrm{KL}}(p\|q)$ | $\int p\log(p/q)$ | nats | `ereps.kl_gaussian`, `ereps.kl_to_uniform` |
# | $L$ | Lagrangian of step 2 | nats | `derivation.mstep_lagrangian` |
#
# The paper also writes $t+1$ for $k+1$ in a few places (Section 4).

# %% [markdown]
# ## 2. Step 1: from the continuous problem to the sample weights
#
# ### 2.1 The continuous problem
#
# eREPS looks for the distribution over parameters with the highest expected return that stays within
# $\epsilon$ of the current policy [ploeger2020, Sec. 4.2; peters2010]:
#
# $$\max_\pi \int \pi(\theta)R(\theta)\,d\theta \quad\text{s.t.}\quad
#   \mathrm{KL}(\pi\|\pi_k) = \int\pi(\theta)\log\frac{\pi(\theta)}{\pi_k(\theta)}d\theta \le \epsilon,
#   \qquad \int\pi(\theta)\,d\theta = 1 .$$
#
# The objective is linear in $\pi$ and the KL is convex in $\pi$, so this is a convex problem; $\pi = \pi_k$
# is strictly feasible ($\mathrm{KL} = 0 < \epsilon$), so Slater's condition holds and **strong duality**
# holds: the primal optimum equals the **infimum** of the dual function over $\eta > 0$, with no gap (for the
# finite problem on the samples of Section 2.2 this is Slater's theorem [boyd2004, Sec. 5.2.3]; over densities
# the same holds for a bounded return, as a juggling time of 0 to 10 s is). The infimum is a minimum, at some
# $\eta^* > 0$, exactly when some $\eta > 0$ meets the KL bound with equality (on the samples: when $\log(N/k)
# > \epsilon$, Section 2.2); otherwise ("No minimiser" in Section 2.2) the dual decreases all the way to $\eta
# \to 0$ and its infimum is the limit there, the largest return (for densities: the essential supremum of $R$
# under $\pi_k$), which no $\eta > 0$ attains. (In the edge case $\log(N/k) = \epsilon$ the limit weights meet
# the bound with equality, yet no $\eta > 0$ does.) With multipliers $\eta \ge 0$ and $\lambda$:
#
# $$\mathcal L(\pi,\eta,\lambda) = \int\pi R + \eta\Big(\epsilon - \int\pi\log\frac{\pi}{\pi_k}\Big)
#   + \lambda\Big(1 - \int\pi\Big).$$
#
# Pointwise stationarity, $R(\theta) - \eta(\log\frac{\pi(\theta)}{\pi_k(\theta)} + 1) - \lambda = 0$,
# gives
#
# $$\pi^*_\eta(\theta) = \frac{\pi_k(\theta)\,e^{R(\theta)/\eta}}{Z(\eta)}, \qquad
#   Z(\eta) = \int\pi_k(\theta)e^{R(\theta)/\eta}d\theta = \mathbb E_{\pi_k}\big[e^{R(\theta)/\eta}\big].$$
#
# Put back into $\mathcal L$: $\int\pi^*\log(\pi^*/\pi_k) = \int\pi^* R/\eta - \log Z$, so the two terms
# with $\int\pi^*R$ cancel and the **dual** is
#
# $$g(\eta) = \eta\epsilon + \eta\log\mathbb E_{\pi_k}\big[e^{R(\theta)/\eta}\big],
#   \qquad \eta^* = \arg\min_{\eta > 0} g(\eta)\ \text{(where the minimum exists)}.$$
#
# ### 2.2 The sample-based dual, and where the paper's $\pi_k(\theta_i)$ and the $1/N$ come from
#
# The robot cannot evaluate $R$ everywhere; it has the $N$ returns $R_i = R(\theta_i)$ at
# $\theta_i \sim \pi_k$. The expectation in $g$ is then estimated by the sample average, which carries
# the $1/N$ and **no density** (the density is already in how the $\theta_i$ were drawn):
#
# $$\mathbb E_{\pi_k}\big[e^{R/\eta}\big] \approx \frac1N\sum_{i=1}^N e^{R_i/\eta}
#   \quad\Longrightarrow\quad
#   g(\eta) = \eta\epsilon + \eta\log\Big(\frac1N\sum_{i=1}^N e^{R_i/\eta}\Big).$$
#
# The paper prints $\eta\epsilon + \eta\log\sum_{i=0}^N \pi_k(\theta_i)\,e^{R_i/\eta}$. It reads like the
# integral $\int\pi_k e^{R/\eta}d\theta$ written as a sum over the samples as if they were grid points of
# unit volume, which they are not: that sum has the unit of a density (per rad$^{15}$ s$^6$ for the
# juggling policy's 15 positions and 6 durations) and no $1/N$. Section 4.1 shows what it does.
#
# The weights follow from the same estimate: an expectation under $\pi^*$ is an expectation under
# $\pi_k$ reweighted by $\pi^*/\pi_k \propto e^{R/\eta}$, so self-normalised over the samples
#
# $$w_i = \frac{e^{R_i/\eta^*}}{\sum_j e^{R_j/\eta^*}} \qquad\text{(printed correctly in the paper)}.$$
#
# The same dual comes out of the finite problem posed directly on the samples: reweight the uniform
# distribution $u_i = 1/N$ to $q$, maximising $\sum_i q_iR_i$ subject to
# $\sum_i q_i\log(Nq_i) \le \epsilon$ and $\sum_i q_i = 1$. That problem is convex and strictly feasible
# too, and its solution is $q = w_{\eta^*}$. The check below solves it with a generic constrained solver.
#
# **Derivatives.** With $\log Z_N(\eta) = \log\frac1N\sum_j e^{R_j/\eta}$ and
# $\partial_\eta\log Z_N = -\frac1{\eta^2}\sum_i w_iR_i$,
#
# $$g'(\eta) = \epsilon + \log Z_N(\eta) - \frac1\eta\sum_iw_iR_i = \epsilon - \mathrm{KL}(w_\eta\|u),
#   \qquad g''(\eta) = \frac{\mathrm{Var}_{w_\eta}(R)}{\eta^3}.$$
#
# Unless all returns are equal, $\mathrm{Var}_{w_\eta}(R) > 0$ for every $\eta > 0$ (all weights are
# positive), so $g$ is **strictly** convex and $\mathrm{KL}(w_\eta\|u)$ falls **strictly** from
# $\log(N/k)$ ($\eta\to0$; $k$ rollouts tied at the best return share the weight) to 0
# ($\eta\to\infty$). Hence $\eta^*$ is the unique root of $\mathrm{KL}(w_\eta\|u) = \epsilon$ when
# $\log(N/k) > \epsilon$; otherwise $g$ has no minimiser over $\eta > 0$, only an infimum (below). The
# weights depend on $R/\eta$ only and a shift of $R$ cancels in the normalisation: $\eta^*$ carries the
# unit of the returns (seconds here), the weights do not depend on it.
#
# **An identity, not a check.** $\mathrm{KL}(w_\eta\|u) = \sum_iw_iR_i/\eta - \log Z_N(\eta)$, so for
# every $\eta$
#
# $$g(\eta) = \sum_iw_{\eta,i}R_i + \eta\,\big(\epsilon - \mathrm{KL}(w_\eta\|u)\big),$$
#
# and at the root $\mathrm{KL} = \epsilon$ the dual's value **is** the expected return under the weights.
# That "strong duality" holds by construction of $\eta^*$ and proves nothing about the code. What can be
# checked independently is that the **generic** minimum of $g$ equals the **generic** maximum of the primal:
# below, scipy's bounded scalar minimiser on $g$ (`derivation.generic_eta_minimum`, on a dual written apart
# from `jugglelib.ereps`, with no derivative and no root finder) against SLSQP on the weights
# (`ereps_generic.slsqp_weights`, which knows no dual).
#
# The checks use the 25 returns of episode 1 of the committed run.

# %%
returns = episode_1["returns"]
epsilon = 2.0
eta_study = derivation.eta_dual_study(returns, epsilon)
solution = eta_study.solution
error = eta_study.derivative_error
checks("g'(eta) = eps - KL(w_eta || u) matches central differences", error < 1e-7, f"max error {error:.1e}")
checks("KL(w_eta || u) falls strictly in eta (g strictly convex)", np.all(np.diff(eta_study.sample_kl) < 0))
checks(
    "eta* from the root finder = the minimiser of g by a generic scalar minimiser; g' = 0 there by central differences",
    abs(eta_study.generic_eta / solution.eta - 1.0) < 1e-6 and abs(eta_study.slope_at_root) < 1e-7,
    f"eta* = {solution.eta:.8g} s, generic minimiser {eta_study.generic_eta:.8g} s, central-difference g'(eta*) = {eta_study.slope_at_root:.1e}",
)
checks(
    "the weights equal the primal optimum found by a generic constrained solver (SLSQP)",
    eta_study.primal_difference < 1e-6,
    f"max |w - q_SLSQP| = {eta_study.primal_difference:.1e}",
)
checks(
    "strong duality between generic solvers: min_eta g (scalar minimiser) = max_q sum q_i R_i (SLSQP)",
    abs(eta_study.duality_gap) < 1e-6,
    f"min g = {eta_study.generic_value:.10f} s, primal optimum {eta_study.primal_value:.10f} s, gap {eta_study.duality_gap:.1e} s",
)
# returns x 1000 with an offset, minimised by the generic scalar minimiser (solve_eta would map the returns
# to (R - max R) / range first, so its weights are unit-free by construction, not by the mathematics)
eta_ratio = eta_study.rescaled_eta / (1000.0 * solution.eta)
checks(
    "returns x 1000 + 7 (generic minimiser, softmax of the raw returns): eta* x 1000, the same weights",
    abs(eta_ratio - 1.0) < 1e-6 and eta_study.rescaled_weight_difference < 1e-6,
    f"eta* ratio - 1 = {eta_ratio - 1.0:.1e}, max weight difference {eta_study.rescaled_weight_difference:.1e}",
)
# without the 1/N, evaluated on its own (not as g + eta log N) and differentiated by central differences
checks(
    "without the 1/N the dual has no minimiser: increasing on the grid, a generic minimiser runs to its lower bound",
    np.all(eta_study.without_mean > 0) and eta_study.lowest_eta < 1.001 * eta_study.lowest_end,
    f"min central-difference derivative {eta_study.without_mean.min():.3f} > 0; generic minimiser at eta = {eta_study.lowest_eta:.2e} s "
    f"(search range ends at {eta_study.lowest_end:.2e} s), where the weights put {eta_study.lowest_max_weight:.3f} on the best rollout",
)

fig, axes = plt.subplots(1, 3, figsize=(14, 3.4))
axes[0].plot(eta_study.zoom, eta_study.g_zoom)
axes[0].axvline(solution.eta, color="k", ls=":", label=f"eta* = {solution.eta:.3f} s")
axes[0].set(xlabel="eta [s]", ylabel="g(eta) [s]", title="eta dual near its minimum")
axes[0].legend()
axes[1].semilogx(eta_study.etas, eta_study.sample_kl)
axes[1].axhline(epsilon, color="k", ls=":", label="epsilon")
axes[1].axvline(solution.eta, color="k", ls=":")
axes[1].set(xlabel="eta [s]", ylabel="KL(w_eta || u) [nats]", title="g' = eps - KL: one root")
axes[1].legend()
weights_by_eta = eta_study.weights_by_eta
axes[2].semilogx(eta_study.weight_etas, weights_by_eta, lw=0.8)
axes[2].axvline(solution.eta, color="k", ls=":")
axes[2].set(xlabel="eta [s]", ylabel="weight w_i of each rollout", title="weights and effective sample size")
ess_axis = axes[2].twinx()
ess_of_eta = 1.0 / np.sum(weights_by_eta**2, axis=1)
ess_axis.semilogx(eta_study.weight_etas, ess_of_eta, color="k", lw=2)
for limit in (1, len(returns)):  # the greedy and the uniform limit
    ess_axis.axhline(limit, color="k", ls=":", lw=0.8)
ess_axis.set_ylabel("effective sample size 1/sum w^2 (black)")
plt.tight_layout()
plt.show()
print(f"at eta*: effective sample size {ereps.effective_sample_size(solution.weights):.2f} of {len(returns)}")
print(
    f"over the plotted eta* x 1e-3 to eta* x 1e3: effective sample size {ess_of_eta[0]:.2f} to {ess_of_eta[-1]:.2f}"
)

# %% [markdown]
# Small $\eta$ is greedy (all weight on the best rollout, effective sample size 1; with $k$ rollouts tied
# at the best, uniform over them and $k$), large $\eta$ is uniform (effective sample size $N$); the bound
# $\epsilon$ picks the temperature in between. Where it is active the effective sample size is at most
# $Ne^{-\epsilon}$ (Section 0): 2.50 here, against $25e^{-2} = 3.38$.
#
# **No minimiser.** With $k$ of $N$ rollouts tied at the best return, $\mathrm{KL}(w_\eta\|u) \to \log(N/k)$
# as $\eta \to 0$. If $\log(N/k) \le \epsilon$ no $\eta > 0$ meets the bound with equality (at $\log(N/k) =
# \epsilon$ only the limit $\eta \to 0$ does; with integer $N, k$ and $\epsilon = 2$ this edge cannot occur,
# as $e^2$ is irrational): $g' > 0$ everywhere and $g$ decreases towards $\eta \to 0$. Its infimum is the
# limit $\lim_{\eta\to0}g(\eta) = \max_iR_i$, which no $\eta > 0$ attains: the dual has no minimiser. Strong
# duality still holds, as the primal optimum is the limit weights, uniform over the $k$ tied rollouts, whose
# expected return is $\max_iR_i$ and whose $\mathrm{KL}(w\|u) = \log(N/k)$ is within the bound (`ereps`
# reports this limit as $\eta^* = 0$; the effective sample size is $k$). For $N = 25$ and $\epsilon = 2$ that
# is $k \ge 25e^{-2} \approx 3.4$, i.e. four or more ties. Section 6 shows why this is the normal case when
# learning to juggle.

# %%
for ties in (3, 4, 25):
    tied_returns = np.r_[np.full(ties, 10.0), np.linspace(0.0, 5.0, 25 - ties)]
    tied = ereps.solve_eta(tied_returns, 2.0)
    uniform = np.allclose(tied.weights[:ties], 1.0 / ties) and np.all(tied.weights[ties:] == 0.0)
    expected = math.log(25 / ties) <= 2.0
    # g - max R at falling eta: positive and falling to 0 where the infimum is not attained
    above_infimum = [derivation.sample_eta_dual(e, tied_returns, 2.0) - 10.0 for e in (1.0, 1e-2, 1e-4)]
    checks(
        f"{ties} ties at the best of 25 returns: "
        + (
            "no minimiser, inf g = max R approached as eta -> 0, uniform over the ties"
            if expected
            else "a minimiser"
        ),
        tied.boundary == expected
        and (not expected or (tied.eta == 0.0 and uniform))
        and (not expected or (all(v > 0 for v in above_infimum) and np.all(np.diff(above_infimum) < 0)))
        and tied.kl <= 2.0 + 1e-12,
        f"eta* = {tied.eta:.3g}, KL(w || u) = {tied.kl:.4f}, log(25/k) = {math.log(25 / ties):.4f}"
        + (
            "; g(eta) - max R at eta = 1, 1e-2, 1e-4 s: " + ", ".join(f"{v:.2e}" for v in above_infimum)
            if expected
            else ""
        ),
    )

# %% [markdown]
# ### 2.3 The sample-based dual tends to the continuous one
#
# For a quadratic return the continuous problem has a closed form: with $\pi_k = \mathcal N(0, I_n)$ and
# $R(\theta) = -|\theta - t|^2$, completing the square gives
# $\mathbb E_{\pi_k}[e^{R/\eta}] = (1+2/\eta)^{-n/2}e^{-|t|^2/(\eta+2)}$ and
# $\pi^*_\eta = \mathcal N\big(\tfrac{2t}{\eta+2}, \tfrac{\eta}{\eta+2}I\big)$
# (`derivation.quadratic_limit`). The sample-based $\eta^*_N$ should tend to the continuous $\eta^*_\infty$
# as $N$ grows, at $n = 21$ and $\epsilon = 2$ (draws of the target $t \sim \mathcal N(0, I)$ and of the
# rollouts; the same draws serve Section 5.1).

# %%
limit_rng = np.random.default_rng(11)
n, limit_epsilon = 21, 2.0
sizes = (25, 100, 400, 1600, 6400, 25600)
limit_draws = choose(40, 10)
limit_study = derivation.plain_limit_study(limit_rng, n, limit_epsilon, sizes, limit_draws)
limits, eta_ratio = limit_study.limits, limit_study.eta_ratio
# KL(pi_k || pi_k+1), the M-step's direction, and KL(pi_k+1 || pi_k), the direction of step 1
plain_at_size, plain_forward = limit_study.plain_at_size, limit_study.plain_forward
for size, ratios in zip(sizes, eta_ratio, strict=True):
    print(
        f"N = {size:5d}: eta*_N / eta*_inf median {np.median(ratios):.3f} (quartiles {np.percentile(ratios, 25):.3f}-{np.percentile(ratios, 75):.3f})"
    )
slope = limit_study.slopes
checks(
    "continuous problem: eta*_inf minimises the closed-form dual g_inf (g_inf'(eta*) = 0 by central differences)",
    max(abs(s) for s in slope) < 1e-6,
    f"max |g_inf'(eta*)| = {max(abs(s) for s in slope):.1e}",
)
checks(
    f"the sample-based eta*_N tends to the continuous eta*_inf (median ratio within 3% at N = {sizes[-1]})",
    abs(np.median(eta_ratio[-1]) - 1.0) < 0.03 and np.median(eta_ratio[0]) < np.median(eta_ratio[-1]),
    f"median ratio {np.median(eta_ratio[0]):.3f} at N = 25, {np.median(eta_ratio[-1]):.3f} at N = {sizes[-1]}",
)

# %% [markdown]
# ## 3. Step 2: the bounded M-step
#
# ### 3.1 The problem and its Lagrangian
#
# Given the weights, the new policy is the weighted maximum-likelihood fit, constrained to stay close to
# the old policy in the **reverse** direction [ploeger2020, App. A; abdolmaleki2017]:
#
# $$\max_{\mu,\Sigma}\ \sum_i w_i\log\mathcal N(\theta_i\mid\mu,\Sigma)
#   \quad\text{s.t.}\quad\mathrm{KL}\big(\mathcal N(\mu_k,\Sigma_k)\,\|\,\mathcal N(\mu,\Sigma)\big)\le\epsilon,$$
#
# $$2\,\mathrm{KL}\big(\mathcal N(\mu_k,\Sigma_k)\|\mathcal N(\mu,\Sigma)\big) =
#   \mathrm{tr}(\Sigma^{-1}\Sigma_k) + (\mu-\mu_k)^T\Sigma^{-1}(\mu-\mu_k) - n + \log\frac{|\Sigma|}{|\Sigma_k|}.$$
#
# With a multiplier $\xi \ge 0$ the Lagrangian $L = \sum_i w_i\log\mathcal N(\theta_i|\mu,\Sigma) +
# \xi\,(\epsilon - \mathrm{KL})$ is
#
# $$L = \tfrac12\Big[-n\log2\pi - \log|\Sigma| - \sum_i w_i(\theta_i-\mu)^T\Sigma^{-1}(\theta_i-\mu)\Big]
#   + \tfrac\xi2\Big[2\epsilon - \mathrm{tr}(\Sigma^{-1}\Sigma_k) - (\mu-\mu_k)^T\Sigma^{-1}(\mu-\mu_k)
#   + n - \log\frac{|\Sigma|}{|\Sigma_k|}\Big].$$
#
# The paper prints the second bracket as
# $\big[2\epsilon - \mathrm{tr}(\Sigma^{-1}\Sigma_k) - n + \log\frac{\Sigma_{k+1}}{\Sigma_k} +
# (\mu-\mu_k)^T\Sigma^{-1}(\mu-\mu_k)\big]$: **three signs are wrong**, those of the $n$ term, of the
# log-determinant ratio and of the quadratic term (only the trace term is right), and the log is of a
# ratio of matrices instead of determinants. The same bracket, with the same three signs, is in the
# printed objective for $\xi$ (Section 3.4). The paper's own gradient lines, however, follow from the
# corrected Lagrangian (checked below), so the error is in the printed Lagrangian, not in the method.
#
# ### 3.2 The closed form
#
# With $\nabla_\mu(\mu-a)^T\Sigma^{-1}(\mu-a) = 2\Sigma^{-1}(\mu-a)$, $\nabla_\Sigma\log|\Sigma| =
# \Sigma^{-1}$ and $\nabla_\Sigma\mathrm{tr}(\Sigma^{-1}A) = -\Sigma^{-1}A\Sigma^{-1}$, and writing
# $\mu_s = \sum_iw_i\theta_i$, $S(\mu) = \sum_iw_i(\theta_i-\mu)(\theta_i-\mu)^T$, $d = \mu-\mu_k$:
#
# $$\nabla_\mu L = \Sigma^{-1}\big[\mu_s + \xi\mu_k - (1+\xi)\mu\big], \qquad
#   \nabla_\Sigma L = \tfrac12\Sigma^{-1}\big[S(\mu) + \xi\Sigma_k + \xi dd^T - (1+\xi)\Sigma\big]\Sigma^{-1}.$$
#
# Both vanish at
#
# $$\mu(\xi) = \frac{\xi\mu_k + \mu_s}{1+\xi}, \qquad
#   \Sigma(\xi) = \frac{S(\mu(\xi)) + \xi\Sigma_k + \xi\,dd^T}{1+\xi}.$$
#
# The scatter is taken about the **new** mean $\mu(\xi)$, as the paper prints it; the denominator is
# $1+\xi$ (the paper's gradient line has $(\xi+1)\Sigma$, but its update prints $1+\eta^*$).
#
# **A reading that explains the formula.** Up to a constant, $-\mathrm{KL}(\pi_k\|\mathcal N) =
# \mathbb E_{\pi_k}[\log\mathcal N]$, so $L = (1+\xi)\,\mathbb E_m[\log\mathcal N(\theta|\mu,\Sigma)] +
# \text{const}$ with the mixture $m = \big(\sum_iw_i\delta_{\theta_i} + \xi\,\pi_k\big)/(1+\xi)$: the bounded
# fit is the maximum-likelihood Gaussian of the weighted rollouts **mixed with $\xi$ parts of the old
# policy**, i.e. the Gaussian with the mixture's mean and covariance. $\xi = 0$ is the plain fit,
# $\xi \to \infty$ keeps $\pi_k$.
#
# ### 3.3 Strong duality and the dual
#
# In the natural parameters $(\Lambda = \Sigma^{-1}, h = \Lambda\mu)$ the log-density $h^T\theta -
# \tfrac12\theta^T\Lambda\theta - A(h,\Lambda)$ is strictly concave (the log-partition $A$ is strictly
# convex), so $\sum_iw_i\log\mathcal N$ is concave and $\mathrm{KL}(\pi_k\|\mathcal N) = -H(\pi_k) -
# \mathbb E_{\pi_k}\log\mathcal N$ is convex: a convex problem, strictly feasible at $\pi_k$ (KL = 0), so
# strong duality holds, and $L(\cdot,\xi) = (1+\xi)\mathbb E_m\log\mathcal N$ is strictly concave with
# the unique maximiser above for every $\xi > 0$ (and for $\xi = 0$ when $S(\mu_s)$ is non-singular).
# The dual $h(\xi) = \sup_{\mu,\Sigma} L$ is a pointwise supremum of functions affine in $\xi$, hence
# convex. For $\xi > 0$ the supremum is attained, $h(\xi) = L(\mu(\xi),\Sigma(\xi),\xi)$; at $\xi = 0$
# with a singular $S(\mu_s)$ it is not: the weighted log-likelihood grows without bound as $\Sigma$
# collapses onto the affine hull of the weighted rollouts, and $h(0) = +\infty$. By the envelope theorem
#
# $$h'(\xi) = \epsilon - \mathrm{KL}(\pi_k\|\pi(\xi)), \qquad \xi^* = \arg\min_{\xi\ge0}h(\xi),$$
#
# and here the minimum is always attained: $h' \to \epsilon > 0$ as $\xi \to \infty$, so $h$ has its
# minimum at $\xi = 0$ or at the root of $h'$ (below).
#
# **The KL falls strictly in $\xi$, so the root is unique.** Convexity of $h$ only says that
# $\mathrm{KL}(\pi_k\|\pi(\xi))$ does not increase. Write $\ell(\pi) = \sum_iw_i\log\pi(\theta_i)$, and
# suppose the KL took the same value $c$ at $\xi_1 < \xi_2$ (so also in between).
# Then $h_c$ (the dual with $\epsilon$ replaced by $c$, which has the same maximisers) has $h_c' = 0$ on
# $[\xi_1,\xi_2]$, so $h_c(\xi_1) = h_c(\xi_2)$, and $L_c(\pi(\xi_2),\xi_1) = \ell(\pi(\xi_2)) +
# \xi_1(c - c) = h_c(\xi_2) = h_c(\xi_1)$: $\pi(\xi_2)$ also maximises $L_c(\cdot,\xi_1)$, whose maximiser is
# unique, so $\pi(\xi_2) = \pi(\xi_1)$. But $\mu(\xi)$ changes with $\xi$ unless $\mu_s = \mu_k$, and then
# $\Sigma(\xi) = (S(\mu_s) + \xi\Sigma_k)/(1+\xi)$ changes unless $S(\mu_s) = \Sigma_k$, in which case
# $\pi(\xi) = \pi_k$ and the KL is 0 for every $\xi$. So, except in that trivial case, the KL falls
# strictly, from $\mathrm{KL}(\xi = 0)$ (the plain fit; $+\infty$ when $S(\mu_s)$ is singular, see below) to 0:
#
# * $\xi^* = 0$ when the plain fit already has $\mathrm{KL} \le \epsilon$ (the bound is inactive, $h'(0) \ge 0$);
# * otherwise $\xi^*$ is the unique root of $\mathrm{KL}(\pi_k\|\pi(\xi)) = \epsilon$ (the bound is active).
#
# **Why a singular scatter makes the KL infinite.** $S(\mu_s)$ has rank at most $m - 1$ when $m$ weights
# are positive, so it is singular when $m \le n$ ($N \le n$, or $\eta^* = 0$ with at most $n$ ties at the
# best return). The plain fit $\mathcal N(\mu_s, S(\mu_s))$ is then a degenerate Gaussian, supported on the
# affine hull of those $m$ rollouts, a subspace of dimension at most $m - 1 < n$. $\pi_k$ gives that
# subspace probability 0, so $\pi_k$ has mass where the new Gaussian has none: $\pi_k$ is not absolutely
# continuous with respect to it, and $\mathrm{KL}(\pi_k\|\pi_{k+1}) = \int\pi_k\log(\pi_k/\pi_{k+1}) =
# +\infty$. The KL is infinite because the supports differ, not because a number overflows; in the
# formula it shows as $\mathrm{tr}(\Sigma^{-1}\Sigma_k) \to \infty$ (like $1/\lambda_{\min}(\Sigma)$)
# outrunning $\log|\Sigma| \to -\infty$ (like $\log\lambda_{\min}$) as $\Sigma$ approaches the singular
# scatter.
#
# For $\xi > 0$, $\Sigma(\xi) \succeq \frac{\xi}{1+\xi}\Sigma_k \succ 0$: even a singular scatter gives a
# proper Gaussian. The paper's **argmax** of the dual has no solution: $h(\xi) \approx \xi\epsilon$
# grows without bound, so $\sup_\xi h = +\infty$ is not attained.
#
# The checks below use a random problem with $n = 5$ parameters and $N = 12$ rollouts.

# %%
thetas, returns_5, mean, cov = derivation.random_problem(np.random.default_rng(1), 5, 12)
weights = ereps.solve_eta(returns_5, 1.0).weights
xi_solution = ereps.solve_xi(thetas, weights, mean, cov, 1.0)

# the bracket that xi/2 multiplies, with each choice of signs of (trace, quadratic, n, log det ratio)
new_mean, new_cov = ereps.constrained_fit(0.3, thetas, weights, mean, cov)
terms = derivation.kl_terms(new_mean, new_cov, mean, cov)
target = 2.0 * (1.0 - ereps.kl_gaussian(mean, cov, new_mean, new_cov))
checks(
    "an identity while derivation.kl_terms and ereps.kl_gaussian agree (two KL implementations): of the 16 sign choices only the corrected one gives 2(eps - KL)",
    derivation.matching_signs(terms, target, 1.0) == [derivation.CORRECT_SIGNS],
    f"2(eps - KL) = {target:.6f}; corrected bracket {terms.bracket(1.0, derivation.CORRECT_SIGNS):.6f}, "
    f"printed {terms.bracket(1.0, derivation.PRINTED_SIGNS):.6f}",
)
# not a check: the two sign vectors are transcriptions (of the derivation and of the paper's App. A)
wrong = derivation.printed_sign_errors()
print(f"the printed bracket differs from the corrected one in the signs of the {', '.join(wrong)} terms")

# the paper's gradient lines against central differences of the corrected and of the printed Lagrangian
mean_error, cov_error, printed_error = derivation.gradient_line_errors(
    mean + 0.3, 1.2 * cov, 0.7, thetas, weights, mean, cov, 1.0
)
checks(
    "the paper's gradient lines are those of the corrected Lagrangian (the Sigma line lacks a harmless 1/2)",
    mean_error < 1e-6 and cov_error < 1e-6 and printed_error > 1e-2,
    f"max error: mean {mean_error:.1e}, 2 x cov {cov_error:.1e}; against the printed Lagrangian {printed_error:.2g}",
)
stationarity, mixture_error = derivation.closed_form_residuals(thetas, weights, mean, cov, 1.0)
checks(
    "the closed form is a stationary point of the corrected Lagrangian (xi = 0.1, 1, 10)",
    stationarity < 1e-6,
    f"max |gradient| {stationarity:.1e}",
)
checks(
    "the closed form has the mean and covariance of the mixture (w-weighted rollouts + xi pi_k)/(1 + xi)",
    mixture_error < 1e-12,
    f"max difference {mixture_error:.1e}",
)

# %% [markdown]
# ### 3.4 The dual $h(\xi)$, its minimum, and the printed objective taken literally
#
# The paper obtains $\xi^*$ as the argmax of
# $\big[-\log|\Sigma| - \sum_iw_i(\theta_i-\mu)^T\Sigma^{-1}(\theta_i-\mu)\big] + \xi\big[2\epsilon -
# \mathrm{tr}(\Sigma^{-1}\Sigma_k) - n + \log\frac{\Sigma_{k+1}}{\Sigma_k} + (\mu-\mu_k)^T\Sigma^{-1}
# (\mu-\mu_k)\big]$ at $\mu(\xi),\Sigma(\xi)$: twice the printed Lagrangian without its constant, with
# the three wrong signs. Taken literally (the log ratio read as determinants, the closed form with
# $1+\xi$), it is **not a dual** of the bounded M-step. $\mu(\xi),\Sigma(\xi)$ maximise the corrected
# Lagrangian, not the printed one, so the envelope argument of Section 3.3 does not apply to it, and
# where it peaks is not where the optimality conditions hold ($\xi^* = 0$ with $\mathrm{KL} \le \epsilon$,
# or $\mathrm{KL} = \epsilon$), except by coincidence. As $\xi\to\infty$ its bracket tends to
# $2\epsilon - 2n$ and the objective behaves like $\xi(2\epsilon - 2n)$: for $n < \epsilon$ it grows
# without bound (no argmax at all); for $n > \epsilon$ it falls without bound (no argmin) and its argmax
# is wherever it happens to peak. Nothing ties that place to $\xi^*$; the problems below show four ways it
# lands (a list of examples, not of every possibility):
#
# * at $\xi = 0$ when it falls from $\xi = 0$ on, as on the $n = 5$ problem and the juggling episode below:
#   the plain fit, **the constraint dropped**;
# * at an interior $\xi$ **below** $\xi^*$, e.g. $n = 2$, $N = 20$, $\epsilon = 1$ below: a
#   stationary point of the printed objective where the KL **still exceeds** $\epsilon$;
# * at an interior $\xi$ **above** $\xi^* > 0$, e.g. $n = 1$, $N = 11$, $\epsilon = 0.75$ below: the KL
#   is then **below** $\epsilon$, a feasible but **over-constrained** update whose weighted likelihood is
#   lower than at the optimum;
# * at an interior $\xi$ also where the bound is **inactive** ($\xi^* = 0$): it then shrinks an update
#   that needed no shrinking ($n = 1$, $\epsilon = 0.5$ below).
#
# The corrected dual's argmin is the constrained optimum.

# %%
xi_study = derivation.xi_dual_study(thetas, weights, mean, cov, 1.0, xi_solution.xi)
kl_of_xi = xi_study.kl_of_xi
checks(
    "KL(pi_k || pi(xi)) falls strictly in xi",
    np.all(np.diff(kl_of_xi) < 0),
    f"from {kl_of_xi[0]:.3g} to {kl_of_xi[-1]:.1e} nats",
)
checks(
    "h'(xi) = eps - KL matches central differences",
    max(xi_study.derivative_errors) < 1e-6,
    f"max relative error {max(xi_study.derivative_errors):.1e}",
)
checks(
    "xi* from the root finder = the minimiser of h by a generic scalar minimiser (no grid point is lower), KL = eps there",
    abs(xi_study.generic_xi / xi_solution.xi - 1.0) < 1e-6
    and xi_study.h_star <= xi_study.h_zoom.min() + 1e-12
    and abs(xi_study.generic_kl - 1.0) < 1e-6,
    f"xi* = {xi_solution.xi:.8g}, generic minimiser {xi_study.generic_xi:.8g}, KL there (plain numpy) {xi_study.generic_kl:.8f}",
)
checks(
    "h(xi)/xi -> eps: the argmax of h is unbounded",
    abs(xi_study.far[-1] - 1.0) < 1e-6,
    "h/xi = " + ", ".join(f"{v:.8f}" for v in xi_study.far),
)

juggling_weights = ereps.solve_eta(episode_1["returns"], 2.0).weights
for label, problem in (
    ("the random problem (n = 5, eps = 1)", (thetas, weights, mean, cov, 1.0)),
    (
        "episode 1 of the juggling run (n = 21, eps = 2)",
        (episode_1["thetas"], juggling_weights, expert.mean, expert.cov, 2.0),
    ),
):
    landing = derivation.printed_xi_landing(*problem)
    checks(
        f"printed xi objective, {label}: falls from xi = 0, so its argmax is xi = 0 and the KL far exceeds eps",
        landing.xi == 0.0 and landing.falls and landing.kl > 10 * problem[4],
        f"argmax xi = {landing.xi:g}, KL there {landing.kl:.4g} nats; corrected dual: xi* = {landing.xi_star:.4g}, KL = {landing.kl_star:.6f}",
    )
# problems on which the printed objective peaks inside (n > eps) or rises for ever (n < eps)
for label, (seed, dimension, count, problem_epsilon) in (
    ("interior argmax below xi*, KL above eps", (17, 2, 20, 1.0)),
    ("interior argmax above xi*, KL below eps (over-constrained)", (14, 1, 11, 0.75)),
    ("interior argmax, bound inactive", (6, 1, 10, 0.5)),
    ("n < eps, no argmax", (0, 1, 10, 1.5)),
):
    case = derivation.printed_xi_case(np.random.default_rng(seed), dimension, count, problem_epsilon)
    stationary = math.isfinite(case.peak) and abs(case.slope) < 1e-5
    if label.startswith("interior argmax below"):
        passed = 0 < case.peak < case.xi_star and stationary and case.kl_peak > problem_epsilon
    elif label.startswith("interior argmax above"):
        passed = (
            0 < case.xi_star < case.peak
            and stationary
            and case.kl_peak < problem_epsilon
            and case.likelihood_peak < case.likelihood_star
        )
    elif label.startswith("interior argmax, bound"):
        passed = case.peak > 0 and stationary and case.xi_star == 0.0 and case.kl_peak < case.kl_star
    else:
        passed = case.peak == math.inf and dimension < problem_epsilon and case.xi_star > 0
    checks(
        f"printed xi objective, {label}",
        passed,
        case.summary(likelihood=label.startswith("interior argmax above")),
    )

fig, axes = plt.subplots(1, 3, figsize=(14, 3.4))
axes[0].plot(xi_study.zoom_xi, xi_study.h_zoom)
axes[0].axvline(xi_solution.xi, color="k", ls=":", label=f"xi* = {xi_solution.xi:.3f}")
axes[0].set(xlabel="xi", ylabel="h(xi) [nats]", title="xi dual near its minimum")
axes[0].legend()
axes[1].loglog(xi_study.xis, kl_of_xi)
axes[1].axhline(1.0, color="k", ls=":", label="epsilon")
axes[1].axvline(xi_solution.xi, color="k", ls=":")
axes[1].set(xlabel="xi", ylabel="KL(pi_k || pi(xi)) [nats]", title="h' = eps - KL: one root")
axes[1].legend()
axes[2].plot(xi_study.plot_xi, xi_study.printed_values)
axes[2].set_xscale("symlog", linthresh=1e-4)  # linear around 0, so xi = 0 (the plain fit) is on the axis
axes[2].set(
    xlabel="xi (linear below 1e-4, log above)",
    ylabel="printed objective [nats]",
    title="the printed objective falls from xi = 0",
)
plt.tight_layout()
plt.show()

# %% [markdown]
# **What $\xi$ does, in two dimensions.** Twelve rollouts from $\pi_k = \mathcal N(0, I)$ (grey circle: one
# standard deviation), weighted towards a target at $(2, 1)$ (dot size: weight). The fitted Gaussian for
# growing $\xi$ slides from the plain weighted fit ($\xi = 0$) back to $\pi_k$ ($\xi\to\infty$); the
# bound $\epsilon = 1$ picks $\xi^*$.

# %%
rng_2d = np.random.default_rng(3)
samples_2d = rng_2d.standard_normal((12, 2))
weights_2d = ereps.solve_eta(-np.sum((samples_2d - [2.0, 1.0]) ** 2, axis=1), 1.0).weights
solution_2d = ereps.solve_xi(samples_2d, weights_2d, np.zeros(2), np.eye(2), 1.0)
fig, ax = plt.subplots(figsize=(8, 5))
ax.scatter(
    *samples_2d.T, s=600 * weights_2d + 5, color="tab:blue", alpha=0.6, label="rollouts (size: weight)"
)
ax.plot(*derivation.ellipse(np.zeros(2), np.eye(2)).T, color="0.6", lw=2, label="pi_k")
shown_xis = sorted((0.0, 0.1, solution_2d.xi, 3.0, 30.0))  # colours and legend in increasing xi
for x, colour in zip(shown_xis, plt.cm.viridis(np.linspace(0, 0.9, len(shown_xis))), strict=True):
    fit_mean, fit_cov = ereps.constrained_fit(x, samples_2d, weights_2d, np.zeros(2), np.eye(2))
    kl = ereps.kl_gaussian(np.zeros(2), np.eye(2), fit_mean, fit_cov)
    ax.plot(
        *derivation.ellipse(fit_mean, fit_cov).T,
        color=colour,
        lw=2.5 if x == solution_2d.xi else 1,
        label=f"xi = {x:.3g}: KL = {kl:.2f}" + (" (xi*)" if x == solution_2d.xi else ""),
    )
    ax.plot(*fit_mean, "o", color=colour, ms=4)
ax.set(xlabel="theta_1", ylabel="theta_2", title="the bounded fit for several xi (eps = 1)", aspect="equal")
ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
plt.show()

# %% [markdown]
# ### 3.5 The bound inactive, a singular scatter, and a generic solver
#
# **$\xi^* = 0$.** When the returns say little (here: pure noise) and there are many rollouts, the plain
# fit stays close to $\pi_k$ and the bound is not needed: $h'(0) = \epsilon - \mathrm{KL}(0) > 0$, $h$
# increases on $\xi \ge 0$, and $\xi^* = 0$. The bounded update is then exactly the plain one.

# %%
rng_inactive = np.random.default_rng(10)
inactive_mean, inactive_cov = np.array([0.5, -1.0]), np.array([[1.0, 0.3], [0.3, 0.5]])
inactive_thetas = inactive_mean + rng_inactive.standard_normal((200, 2)) @ np.linalg.cholesky(inactive_cov).T
inactive_returns = rng_inactive.standard_normal(200)
bounded = ereps.update(inactive_thetas, inactive_returns, inactive_mean, inactive_cov, 1.0)
plain = ereps.update(inactive_thetas, inactive_returns, inactive_mean, inactive_cov, 1.0, constrained=False)
slsqp_mean, slsqp_cov = ereps_generic.slsqp_mstep(
    inactive_thetas, bounded.weights, inactive_mean, inactive_cov, 1.0
)
checks(
    "a problem with the bound inactive: KL(0) < eps, xi* = 0, the update equals the plain fit and SLSQP's optimum",
    plain.kl < 1.0
    and bounded.xi == 0.0
    and np.allclose(bounded.mean, plain.mean, rtol=1e-12, atol=1e-12)
    and np.allclose(bounded.cov, plain.cov, rtol=1e-12, atol=0)
    and np.max(np.abs(slsqp_mean - bounded.mean)) < 1e-6
    and np.max(np.abs(slsqp_cov - bounded.cov)) < 1e-6,
    f"KL(0) = {plain.kl:.4f} nats, h'(0) = {1.0 - plain.kl:.4f} > 0, xi* = {bounded.xi}",
)

# %% [markdown]
# **A singular scatter** ($N = 3 < n = 21$, $\epsilon = 1$). Since $\log 3 = 1.10 > \epsilon$, step 1 has a
# minimiser $\eta^* > 0$ and all three weights are positive (with $\epsilon = 2 > \log 3$ it would have none:
# $\eta^* = 0$, all weight on the best rollout, and the plain fit a point mass). The plain fit is a
# degenerate Gaussian on the plane through the three rollouts (its scatter has rank 2), $\pi_k$ has mass
# off that plane, so $\mathrm{KL}(\xi = 0) = \infty$ (Section 3.3); the bounded update is still a proper
# Gaussian with the bound active.

# %%
singular_thetas, singular_returns, singular_mean, singular_cov = derivation.random_problem(
    np.random.default_rng(2), 21, 3
)
singular = ereps.update(singular_thetas, singular_returns, singular_mean, singular_cov, 1.0)
singular_plain = ereps.update(
    singular_thetas, singular_returns, singular_mean, singular_cov, 1.0, constrained=False
)
scatter_rank = int(np.linalg.matrix_rank(singular_plain.cov))
singular_kl = derivation.kl_terms(
    singular.mean, singular.cov, singular_mean, singular_cov
).kl()  # plain numpy
checks(
    "singular scatter: eta* > 0 with 3 positive weights, scatter of rank 2, KL(0) = inf, xi* > 0, "
    "KL = eps (plain numpy), covariance positive definite",
    singular.eta > 0
    and np.all(singular.weights > 0)
    and scatter_rank == 2
    and singular_plain.kl == math.inf
    and singular.xi > 0
    and abs(singular_kl - 1.0) < 1e-9
    and np.all(np.linalg.eigvalsh(singular.cov) > 0),
    f"eta* = {singular.eta:.4g}, weights {np.round(singular.weights, 4).tolist()}, rank {scatter_rank}; "
    f"xi* = {singular.xi:.4g}, KL = {singular_kl:.10f}, smallest eigenvalue {np.linalg.eigvalsh(singular.cov)[0]:.2e}",
)

# %% [markdown]
# **Against a generic constrained solver.** `ereps_generic.slsqp_mstep` poses the same M-step to
# scipy's SLSQP (over the mean and a log-diagonal Cholesky factor, with analytic gradients, started at
# $\pi_k$), with no closed form. On random problems the closed form must agree with it, and no feasible
# point SLSQP finds may have a higher weighted log-likelihood.

# %%
comparison_rng = np.random.default_rng(3)
sizes_n = [(int(comparison_rng.integers(3, 6)), None) for _ in range(choose(40, 6))] + [(21, 25)] * choose(
    3, 1
)
comparison = derivation.closed_form_vs_slsqp(comparison_rng, sizes_n)
used = sorted({dimension for dimension, _ in sizes_n})
print(f"{len(sizes_n)} problems with n in {used}; the bound is active in {comparison.active} of them")
checks(
    "closed form = SLSQP optimum (mean)",
    comparison.worst_mean < 1e-5,
    f"max |difference| / old std = {comparison.worst_mean:.1e}",
)
checks(
    "closed form = SLSQP optimum (covariance)",
    comparison.worst_cov < 1e-5,
    f"max |difference| / old variance = {comparison.worst_cov:.1e}",
)
checks(
    "SLSQP finds no better feasible point than the closed form",
    comparison.worst_gain < 1e-9,
    f"max log-likelihood gain of SLSQP {comparison.worst_gain:.1e} nats",
)
checks(
    "KL = eps wherever the bound is active (KL recomputed with plain numpy)",
    comparison.worst_kl < 1e-9,
    f"max |KL - eps| = {comparison.worst_kl:.1e}",
)

# %% [markdown]
# And the KL formula itself, with the log of the **determinant** ratio, against a Monte Carlo estimate
# of $\mathbb E_{\pi_k}[\log\pi_k(\theta) - \log\pi_{k+1}(\theta)]$:

# %%
mc_rng = np.random.default_rng(4)
mean0, cov0 = derivation.random_gaussian(mc_rng, 4)
mean1, cov1 = mean0 + 0.3 * mc_rng.standard_normal(4), cov0 * mc_rng.uniform(0.7, 1.5) + 0.1 * np.eye(4)
mc_samples = mc_rng.multivariate_normal(mean0, cov0, size=choose(400_000, 100_000))
log_ratio = stats.multivariate_normal(mean0, cov0).logpdf(mc_samples) - stats.multivariate_normal(
    mean1, cov1
).logpdf(mc_samples)
estimate, standard_error = log_ratio.mean(), log_ratio.std() / math.sqrt(len(log_ratio))
kl_formula = ereps.kl_gaussian(mean0, cov0, mean1, cov1)
checks(
    "the KL formula (log of the determinant ratio) matches Monte Carlo within 4 standard errors",
    abs(kl_formula - estimate) < 4 * standard_error,
    f"{kl_formula:.4f} vs {estimate:.4f} +- {standard_error:.4f}",
)

# %% [markdown]
# ## 4. The paper's printed expressions, exactly
#
# Section 4.2 and Appendix A of [ploeger2020] print the update twice; the list covers both. "Shown in"
# names the section of this notebook whose checks show the difference.
#
# | # | printed | corrected | shown in |
# |---|---|---|---|
# | 1 | eta dual $\eta\epsilon + \eta\log\sum_{i=0}^N\pi_k(\theta_i)\exp(R_i/\eta)$ | $\eta\epsilon + \eta\log\frac1N\sum_{i=1}^N\exp(R_i/\eta)$: no density factor, a $1/N$ | 2.2, 4.1 |
# | 2 | Lagrangian (App. A), $\tfrac\xi2[\ldots - n \ldots]$ | $+n$ | 3.1, 3.3 |
# | 3 | Lagrangian, $+\log(\Sigma_{k+1}/\Sigma_k)$ | $-\log(\lvert\Sigma_{k+1}\rvert/\lvert\Sigma_k\rvert)$: sign, and determinants instead of a ratio of matrices | 3.1, 3.5 |
# | 4 | Lagrangian, $+(\mu_{k+1}-\mu_k)^T\Sigma_{k+1}^{-1}(\mu_{k+1}-\mu_k)$ | $-$ | 3.1, 3.3 |
# | 5 | the xi objective (Sec. 4.2 and App. A): the same three signs and the matrix ratio | as in 2-4 | 3.4 |
# | 6 | $\xi^* = \arg\max_\xi$ | $\arg\min_{\xi\ge0}$ of the corrected dual. The printed objective is no dual: its argmax meets the optimality conditions only by coincidence. Examples: $\xi = 0$ (the constraint dropped), an interior $\xi < \xi^*$ (KL above $\epsilon$), an interior $\xi > \xi^*$ (KL below $\epsilon$: over-constrained), an interior $\xi > 0$ where $\xi^* = 0$, none at all for $n < \epsilon$; the corrected dual's supremum is $+\infty$, not attained | 3.4 |
# | 7 | $\Sigma_{k+1} = (\ldots)/(1+\eta^*)$ | $/(1+\xi^*)$, as the paper's own gradient line gives | 3.3, 4.2 |
# | 8 | gradient lines: $\sum_iw_i\boldsymbol\theta$, $\nabla_{\mu_{t+1}}$, $\Sigma_{t+1}$; $\lvert\Sigma_{t+1}\rvert$ in the App. A objective | $\boldsymbol\theta_i$; $k+1$ | 3.3 |
# | 9 | $\nabla_\Sigma L = \Sigma^{-1}(\ldots)\Sigma^{-1}$ | $\tfrac12\Sigma^{-1}(\ldots)\Sigma^{-1}$ (harmless: it is set to 0) | 3.3 |
# | 10 | sums over $i = 0..N$ (N + 1 rollouts) next to $i = 1..N$ | $i = 1..N$ | |
# | 11 | spline coefficients $a_2 = 3(q_{i+1}-q_i)t_i^2 - (\dot q_{i+1}+2\dot q_i)t_i$, $a_3 = 2(q_i-q_{i+1})t_i^3 + (\dot q_{i+1}+\dot q_i)t_i^2$ [Sec. 4.1] | divide by $t_i^2$, $t_i$, $t_i^3$, $t_i^2$ | notebook 01 |
#
# Printed **correctly**: the weights $w_i$; the mean update $\mu_{k+1} = (\xi^*\mu_k + \mu_s)/(1+\xi^*)$;
# the scatter $\Sigma_s$ about the new mean $\mu_{k+1}$; the KL directions of both steps; the
# gradient lines up to items 8-9.
#
# Two statements of the appendix need a qualification. "This approach [plain eREPS] works well if $N \gg n$.
# In this case the KL divergence between two consecutive parametrized policies is smaller than $\epsilon$"
# names no direction. In the direction the M-step bounds, $\mathrm{KL}(\pi_k\|\pi_{k+1})$, it fails: for the
# quadratic return of Section 5.1 the KL tends to a value above $\epsilon$. In the direction of the constraint
# of the paper's Eq. (1), $\mathrm{KL}(\pi_{k+1}\|\pi_k)$, the natural reading (the sentence follows Eq. (1)
# in App. A, and the appendix then says the M-step's KL is "switched compared to" it), it is right in the
# limit: as $N\to\infty$ that KL tends to at most $\epsilon$ (equal to $\epsilon$ for the quadratic return of
# Section 5.1); only "smaller than" is too strong at finite $N$, where it is still above $\epsilon$ in every
# case shown. And "for small KL divergences both projections are comparable" is true to second order, but
# $\epsilon = 2$ is not small (Section 5.1).
#
# ### 4.1 The density factor in the eta dual
#
# **A change of unit.** Measure the parameters in a unit $c$ times smaller, $\theta' = c\,\theta$. A
# density of an $n$-dimensional vector scales as $\pi_k'(\theta') = c^{-n}\pi_k(\theta)$, so the printed
# dual changes by
#
# $$g_p'(\eta) - g_p(\eta) = \eta\log c^{-n} = -\,n\,\eta\log c,$$
#
# exactly as if the bound were $\epsilon - n\log c$. The correct dual does not change at all.
#
# **Its minimum, if any.** $g_p$ is convex in $\eta$ (the perspective of a log-sum-exp), and its derivative
# $g_p'(\eta) = \epsilon + \mathbb E_v[\log\pi_k(\theta)] + H(v)$, with the printed dual's own weights
# $v_i \propto \pi_k(\theta_i)e^{R_i/\eta}$, rises from $\epsilon + \log\pi_k(\theta_{best})$ at
# $\eta\to0$ to $\epsilon + \log\sum_i\pi_k(\theta_i)$ at $\eta\to\infty$. So the printed dual
#
# * has no minimiser, its infimum approached as $\eta \to 0$ (all weight on the best rollout; a unique best
#   return is assumed here, as `derivation.printed_eta_minimiser` requires), when
#   $\epsilon \ge -\log\pi_k(\theta_{best})$,
# * is **unbounded below** when $\epsilon < -\log\sum_i\pi_k(\theta_i)$: its slope tends to
#   $\epsilon + \log\sum_i\pi_k(\theta_i) < 0$ as $\eta \to \infty$, so $g_p(\eta) \to -\infty$ (at
#   equality it decreases to the limit $\sum_ip_iR_i$, not attained);
# * and has an **interior** minimum otherwise: it does not always degenerate.
#
# The second case is no numerical accident: the printed dual is the correct dual of another problem.
# With the reference distribution $p_i = \pi_k(\theta_i)/\sum_j\pi_k(\theta_j)$ over the rollouts,
#
# $$g_p(\eta) = \eta\Big(\epsilon + \log\sum_j\pi_k(\theta_j)\Big) + \eta\log\sum_ip_ie^{R_i/\eta},$$
#
# the dual of eREPS against $p$: maximise $\sum_iq_iR_i$ subject to $\mathrm{KL}(q\|p) \le \epsilon +
# \log\sum_j\pi_k(\theta_j)$. Where that bound is negative no $q$ meets it ($\mathrm{KL} \ge 0$): the primal
# is infeasible and its dual unbounded below. Where it is 0 only $q = p$ is feasible; as $\eta \to \infty$
# the printed weights tend to $p$, proportional to the density, not uniform.
#
# Since a change of unit shifts both ends by $-n\log c$, every problem has a band of units in which the
# printed dual has an interior minimum, but its weights then meet the KL budget only by accident: their
# $\mathrm{KL}(w\|u)$ moves with the unit. (With the correct $\frac1N$ in place of $\pi_k(\theta_i)$ the
# two ends are $\epsilon - \log N$ and $\epsilon$: the condition $\log N > \epsilon$ of Section 2.)
#
# The checks use a 2-D problem (25 rollouts, $\epsilon = 1$) in a family of units, and the juggling
# episode 1 in radians.

# %%
typo_rng = np.random.default_rng(5)
typo_mean, typo_cov = np.zeros(2), np.diag([0.04, 0.09])
typo_thetas = typo_rng.multivariate_normal(typo_mean, typo_cov, size=25)
typo_returns = 10.0 * np.exp(-np.sum((typo_thetas - 0.2) ** 2, axis=1) / 0.05)
typo_epsilon = 1.0
units = np.exp(np.linspace(-1.5, 4.5, 121))
typo = derivation.printed_eta_units(typo_thetas, typo_returns, typo_mean, typo_cov, typo_epsilon, units)
correct = typo.correct

checks(
    "an identity (checks log_density and the helper): a change of unit by c shifts the printed dual by -n eta log c (n = 2, c = 3, eta = 0.7)",
    abs(typo.shift - (-2 * 0.7 * math.log(3.0))) < 1e-12,
    f"shift {typo.shift:.12f}, -n eta log c = {-2 * 0.7 * math.log(3.0):.12f}",
)
checks(
    "not always degenerate: in units c = 3 and c = 6 the printed dual has interior minima (g_p' = 0 there), at different eta, and both miss the KL budget",
    all(0 < e < math.inf for e in typo.interior_eta)
    and max(abs(s) for s in typo.slopes) < 1e-10
    and abs(math.log(typo.interior_eta[0] / typo.interior_eta[1])) > 0.1
    and all(abs(k - typo_epsilon) > 0.1 for k in typo.interior_kl),
    ", ".join(
        f"c = {c:g}: eta = {e:.4g}, KL(w||u) = {k:.3f}"
        for c, e, k in zip(typo.interior, typo.interior_eta, typo.interior_kl, strict=True)
    )
    + f"; correct dual (any unit): eta* = {correct.eta:.4g}, KL = {correct.kl:.6f}",
)
degenerate = typo.degenerate
deg_density = derivation.log_density_in_unit(typo_thetas, typo_mean, typo_cov, 180 / math.pi)
deg_bound = typo_epsilon + float(special.logsumexp(deg_density))  # the KL bound of eREPS against p
deg_slopes = [derivation.printed_eta_dual(e, typo_returns, deg_density, typo_epsilon) / e for e in (1e3, 1e6)]
checks(
    "in radians the printed dual sends eta -> 0 (greedy); in degrees eps + log sum pi_k(theta_i) < 0 and it is unbounded below (g_p(eta)/eta tends to that negative bound)",
    degenerate["rad"] == 0.0
    and degenerate["deg"] == math.inf
    and deg_bound < 0
    and abs(deg_slopes[-1] - deg_bound) < 1e-4 * abs(deg_bound),
    f"rad: eta = {degenerate['rad']}; deg: eps + log sum pi_k(theta_i) = {deg_bound:.4f}, "
    f"g_p(eta)/eta = {deg_slopes[0]:.4f} at eta = 1e3, {deg_slopes[1]:.4f} at 1e6",
)
juggling_log_density = stats.multivariate_normal(expert.mean, expert.cov).logpdf(episode_1["thetas"])
best = int(np.argmax(episode_1["returns"]))
checks(
    "juggling episode 1 in rad and s: eps + log pi_k(theta_best) > 0, so the printed dual puts all weight on one rollout",
    2.0 + juggling_log_density[best] > 0
    and derivation.printed_eta_minimiser(episode_1["returns"], juggling_log_density, 2.0) == 0.0,
    f"eps + log pi_k(theta_best) = {2.0 + juggling_log_density[best]:.1f} (n = 21, exploration std 0.007 rad or s per coordinate)",
)

fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
printed_eta = typo.printed_eta
band = units[np.isfinite(printed_eta) & (printed_eta > 0)]
for ax in axes:
    ax.axvspan(band.min(), band.max(), color="tab:green", alpha=0.15, label="interior minimum")
axes[0].semilogx(units, typo.printed_kl, label="printed dual")
axes[0].axhline(typo_epsilon, color="k", ls=":", label="epsilon (correct dual, every unit)")
axes[0].set(
    xlabel="unit factor c (theta' = c theta; rad: c = 1, deg: c = 57.3)",
    ylabel="KL(w || u) [nats]",
    title="the printed weights' KL moves with the unit",
)
axes[0].legend(fontsize=8)
inside = np.isfinite(printed_eta) & (printed_eta > 0)
axes[1].loglog(units[inside], printed_eta[inside], label="printed dual's eta")
axes[1].axhline(correct.eta, color="k", ls=":", label="correct eta*")
axes[1].set(
    xlabel="unit factor c", ylabel="eta [return units]", title="the printed minimiser, where it exists"
)
axes[1].legend(fontsize=8)
plt.tight_layout()
plt.show()

# %% [markdown]
# ### 4.2 The $1+\eta^*$ denominator
#
# $\eta^*$ carries the unit of the returns, $\xi^*$ is dimensionless. Dividing by $1+\eta^*$ makes the new
# covariance depend on whether the returns are counted in seconds or milliseconds, and it breaks the
# bound; the paper's own gradient line, $\ldots - (\xi+1)\Sigma$, gives $1+\xi^*$. The returns of this
# random problem are negative squared distances, not durations; what matters is only that a change of
# their unit (here a factor 1000, as from s to ms) scales $\eta^*$.

# %%
d_thetas, d_returns, d_mean, d_cov = derivation.random_problem(np.random.default_rng(6), 6, 20)
result = ereps.update(d_thetas, d_returns, d_mean, d_cov, 1.0)
step = np.asarray(result.mean) - d_mean
centred = d_thetas - result.mean
numerator = (
    (centred * result.weights[:, None]).T @ centred + result.xi * d_cov + result.xi * np.outer(step, step)
)
denominator_kls = {}
for unit, factor in (("x 1", 1.0), ("x 1000", 1000.0)):
    eta_unit = ereps.solve_eta(factor * d_returns, 1.0).eta
    denominator_kls[unit] = ereps.kl_gaussian(d_mean, d_cov, result.mean, numerator / (1 + eta_unit))
    print(
        f"returns {unit:6s}: eta* = {eta_unit:.4g}, KL with the 1 + eta* denominator = {denominator_kls[unit]:.4g} nats"
    )
print(f"with 1 + xi* (xi* = {result.xi:.4g}): KL = {result.kl:.6f} nats for either scale of the returns")
checks(
    "1 + eta* makes the covariance depend on the scale of the returns and breaks the bound",
    min(denominator_kls.values()) > 1.1
    and abs(math.log(denominator_kls["x 1000"] / denominator_kls["x 1"])) > 1.0
    and abs(result.kl - 1.0) < 1e-12,
    ", ".join(f"{u}: {k:.4g}" for u, k in denominator_kls.items()),
)

# %% [markdown]
# ## 5. Plain eREPS against the bound
#
# Plain eREPS bounds the KL between the weights and the uniform distribution over the samples, but fits
# the new Gaussian by unconstrained weighted maximum likelihood. At the paper's size, $N = 25$ rollouts in
# $n = 21$ dimensions with $\epsilon = 2$, that fit is nearly singular and
# $\mathrm{KL}(\pi_k\|\pi_{k+1})$ is orders of magnitude above $\epsilon$. The KL is affine invariant,
# so $\pi_k = \mathcal N(0, I)$ loses no generality. Three kinds of returns (`derivation.ablation_returns`):
# smooth, juggling-like durations (0 to 10 s, many ties) and pure noise.
#
# Some plain fits have no finite KL in double precision; they are counted, not dropped, and they are of
# two kinds. A fit with at most $n$ rollouts of positive weight (here: $\eta^* = 0$ with at most 21 ties at
# the best duration) is **exactly** singular, supported on a subspace that $\pi_k$ gives probability 0,
# and its KL is infinite (Section 3.3). A fit with all 25 weights positive is non-singular and its KL is
# finite, but where the smallest weights are tiny the scatter's smallest eigenvalues fall below rounding
# (about $10^{-16}$ of the largest), the Cholesky factorisation fails, and the KL, of the order of
# $1/\lambda_{\min}$, is beyond what double precision resolves. The code reports both as `inf`.

# %%
ablation_rng = np.random.default_rng(7)
n_draws = choose(2000, 60)
plain_kl, bounded_kl, bounded_xi, positive_weights = {}, {}, {}, {}
for kind in derivation.RETURN_KINDS:
    plain_kl[kind], bounded_kl[kind], bounded_xi[kind], positive_weights[kind] = derivation.update_kls(
        kind, 21, 25, 2.0, n_draws, ablation_rng
    )
    kind_xi = bounded_xi[kind]
    ratio = plain_kl[kind] / 2.0
    not_finite = ~np.isfinite(ratio)
    exactly = int(np.sum(not_finite & (positive_weights[kind] <= 21)))
    print(
        f"{kind:9s}: plain eREPS KL / eps: median {np.median(ratio):.3g}, quartiles {np.percentile(ratio, 25):.3g}-"
        f"{np.percentile(ratio, 75):.3g}; inf in {np.sum(not_finite)} of {n_draws} ({exactly} exactly singular, "
        f"<= 21 positive weights; {np.sum(not_finite) - exactly} numerically singular, all 25 positive); "
        f"bounded: max KL {bounded_kl[kind].max():.12f}, xi* > 0 in {np.sum(kind_xi > 0)} of {n_draws}"
    )
checks(
    "every plain fit with at most n = 21 positive weights (exactly singular) has KL = inf",
    all(np.all(~np.isfinite(plain_kl[k][positive_weights[k] <= 21])) for k in plain_kl),
    ", ".join(f"{k}: {np.sum(positive_weights[k] <= 21)} such draws" for k in plain_kl),
)
# the ranges the medians of both modes fall in (full mode: 2000 draws; test mode: 60)
expected = {"smooth": (3e4, 1e6), "durations": (1e3, 3e4), "noise": (5e3, 1e5)}
checks(
    "plain eREPS: median KL / eps is 10^4.5-10^6 (smooth), 10^3-10^4.5 (durations), 10^3.7-10^5 (noise)",
    all(low < np.median(plain_kl[k] / 2.0) < high for k, (low, high) in expected.items()),
    ", ".join(f"{k}: {np.median(plain_kl[k] / 2.0):.3g}" for k in expected),
)
checks(
    "plain eREPS exceeds the bound in at least 99% of draws of every kind",
    all(np.mean(plain_kl[k] > 2.0) >= 0.99 for k in plain_kl),
    ", ".join(f"{k}: {100 * np.mean(plain_kl[k] > 2.0):.1f}%" for k in plain_kl),
)
checks(
    "tolerance (ereps' own KL, which its root finder drives to eps): the bounded update meets KL <= eps in every draw, with equality to 1e-12 wherever xi* > 0",
    all(
        np.all(v <= 2.0) and np.all(np.abs(v[xi > 0] - 2.0) < 1e-12)
        for v, xi in zip(bounded_kl.values(), bounded_xi.values(), strict=True)
    ),
    f"largest KL {max(v.max() for v in bounded_kl.values()):.14f} nats",
)

fig, axes = plt.subplots(1, 3, figsize=(14, 3.2), sharey=True)
for ax, kind in zip(axes, derivation.RETURN_KINDS, strict=True):
    values = plain_kl[kind] / 2.0
    finite = values[np.isfinite(values)]
    bins = np.linspace(0.0, math.ceil(np.log10(finite.max())) + 1.0, 41)
    ax.hist(np.log10(finite), bins=bins, color="tab:blue", label="finite KL")
    infinite = int(np.sum(~np.isfinite(values)))
    ax.bar(
        bins[-1] + 1.0,
        infinite,
        width=0.8,
        color="tab:red",
        label=f"KL = inf (singular in double precision): {infinite} draws",
    )
    ticks = np.arange(0.0, bins[-1] + 0.5, 2.0 if bins[-1] < 12 else 4.0)
    ax.set_xticks([*ticks, bins[-1] + 1.0], [f"{t:g}" for t in ticks] + ["inf"])
    ax.axvline(0.0, color="k", ls=":", label="KL = eps (the bounded update)")
    ax.set(
        xlabel="log10 KL(pi_k || pi_k+1) / eps", title=f"plain eREPS, {kind} returns ({len(values)} draws)"
    )
    ax.legend(fontsize=7)
axes[0].set_ylabel("draws")
plt.tight_layout()
plt.show()

# %% [markdown]
# ### 5.1 More rollouts do not make plain eREPS respect the M-step's bound
#
# The appendix says plain eREPS "works well if $N \gg n$", when "the KL divergence between two consecutive
# parametrized policies is smaller than $\epsilon$", without naming the direction of the KL. As
# $N\to\infty$ the weighted fit tends to $\hat N$, the Gaussian with the mean and covariance of the
# continuous solution $\pi^*$ of step 1 (Section 2.3): the moment projection (M-projection) of $\pi^*$
# onto the Gaussians. Step 1 makes $\mathrm{KL}(\pi^*\|\pi_k) = \epsilon$. The answer depends on the
# direction.
#
# **In the direction of step 1, $\mathrm{KL}(\pi_{k+1}\|\pi_k)$** (that of the paper's Eq. (1), in App. A),
# the limit is bounded, for any return. $\log\hat N - \log\pi_k$ is a quadratic in
# $\theta$, and a quadratic has the same expectation under $\pi^*$ and under $\hat N$ (they share their
# first and second moments), so
#
# $$\mathrm{KL}(\pi^*\|\pi_k) - \mathrm{KL}(\pi^*\|\hat N) = \mathbb E_{\pi^*}\big[\log\hat N - \log\pi_k\big]
#   = \mathbb E_{\hat N}\big[\log\hat N - \log\pi_k\big] = \mathrm{KL}(\hat N\|\pi_k)
#   \quad\Longrightarrow\quad \mathrm{KL}(\hat N\|\pi_k) = \epsilon - \mathrm{KL}(\pi^*\|\hat N) \le \epsilon$$
#
# (Pythagoras for the M-projection). For the quadratic return $\pi^*$ is itself Gaussian, $\hat N = \pi^*$,
# and the limit is exactly $\epsilon$; for a return whose $\pi^*$ is not Gaussian it is below $\epsilon$
# (`derivation.moment_projection` solves step 1 in one dimension by quadrature; the cell below uses a
# bump-shaped return). So here the paper's sentence is right as $N\to\infty$; only
# "smaller than" is too strong at finite $N$: in the draws below this KL is above $\epsilon$ at every $N$
# and falls towards it from above.
#
# **In the direction of the M-step, $\mathrm{KL}(\pi_k\|\pi_{k+1})$**, the one the bounded update
# constrains, the limit is $\mathrm{KL}(\pi_k\|\hat N)$, and for the quadratic return that is larger
# than $\epsilon$: with $\pi^* = \mathcal N(m, s^2I)$, $s^2 = \eta/(\eta+2) < 1$,
#
# $$2\,\mathrm{KL}(\pi_k\|\pi^*) - 2\,\mathrm{KL}(\pi^*\|\pi_k) =
#   n\big(s^{-2} - s^2 - 2\log s^{-2}\big) + |m|^2(s^{-2} - 1) > 0,$$
#
# because $x - 1/x - 2\log x > 0$ for $x = s^{-2} > 1$. So in the direction the M-step bounds, the plain
# update's KL tends to a limit **above** $\epsilon$ however many rollouts there are, and the two directions
# of the KL are not comparable at $\epsilon = 2$. The draws of Section 2.3 show both directions (smooth
# returns, $n = 21$, $\epsilon = 2$).

# %%
limit_kl = np.array([limit.kl_reverse for limit in limits])
print("plain eREPS, median over draws [nats]:  KL(pi_k || pi_k+1) (M-step)   KL(pi_k+1 || pi_k) (step 1)")
for size, values, forward in zip(sizes, plain_at_size, plain_forward, strict=True):
    print(f"N = {size:5d}: {np.median(values):36.4g} {np.median(forward):28.4g}")
print(
    f"N -> inf (closed form): KL(pi_k || pi*) median {np.median(limit_kl):.4f} nats, range {limit_kl.min():.4f}-{limit_kl.max():.4f}; "
    f"KL(pi* || pi_k) = {limits[0].kl_forward:.4f} (= eps by construction of eta*_inf)"
)
# a return whose pi* is not Gaussian (n = 1, pi_k = N(0, 1), a bump of height 10 at theta = 1.5), by quadrature
bump = derivation.moment_projection(lambda theta: 10.0 * np.exp(-2.0 * (theta - 1.5) ** 2), limit_epsilon)
print(
    f"bump return, n = 1: KL(pi* || pi_k) = {bump.kl_star_to_k:.6f} (= eps by construction), "
    f"KL(pi* || N-hat) = {bump.kl_star_to_fit:.4f}, KL(N-hat || pi_k) = {bump.kl_fit_to_k:.4f}, "
    f"KL(pi_k || N-hat) = {bump.kl_k_to_fit:.4g} nats"
)
checks(
    "an identity (checks the quadrature and the moment matching of derivation.moment_projection): "
    "Pythagoras for the M-projection, KL(N-hat || pi_k) = eps - KL(pi* || N-hat), bump return",
    abs(bump.kl_fit_to_k + bump.kl_star_to_fit - limit_epsilon) < 1e-9,
    f"{bump.kl_fit_to_k:.6f} + {bump.kl_star_to_fit:.6f} - {limit_epsilon:g} = "
    f"{bump.kl_fit_to_k + bump.kl_star_to_fit - limit_epsilon:.1e}",
)
checks(
    "a non-Gaussian pi* (bump return, n = 1): it is not Gaussian (KL(pi* || N-hat) > 0), so its Gaussian fit "
    "is strictly below eps in step 1's direction, and above eps in the M-step's direction",
    bump.kl_star_to_fit > 0.0 and bump.kl_fit_to_k < limit_epsilon and bump.kl_k_to_fit > limit_epsilon,
    f"KL(pi* || N-hat) = {bump.kl_star_to_fit:.4f}, KL(N-hat || pi_k) = {bump.kl_fit_to_k:.4f} < {limit_epsilon:g}, "
    f"KL(pi_k || N-hat) = {bump.kl_k_to_fit:.4g}",
)
checks(
    "the N -> inf limit of plain eREPS's KL in the M-step's direction, KL(pi_k || pi*), exceeds eps for every target",
    np.all(limit_kl > 2.0),
    f"min {limit_kl.min():.4f} > 2",
)
checks(
    f"M-step's direction: plain eREPS's median KL falls with N towards that limit and is still above eps at N = {sizes[-1]}",
    np.all(np.diff(np.median(plain_at_size, axis=1)) < 0)
    and np.median(plain_at_size[-1]) > 2.0
    and abs(np.median(plain_at_size[-1]) / np.median(limit_kl) - 1.0) < 0.1,
    f"median at N = {sizes[-1]}: {np.median(plain_at_size[-1]):.3f} nats against the limit {np.median(limit_kl):.3f}",
)
checks(
    f"step 1's direction: the median KL(pi_k+1 || pi_k) falls with N towards eps, is above eps at every N "
    f"and within 5% of it at N = {sizes[-1]}",
    np.all(np.diff(np.median(plain_forward, axis=1)) < 0)
    and np.all(np.median(plain_forward, axis=1) > 2.0)
    and np.median(plain_forward[-1]) < 1.05 * 2.0,
    f"median at N = {sizes[-1]}: {np.median(plain_forward[-1]):.3f} nats",
)
fig, ax = plt.subplots(figsize=(6.5, 3.6))
ax.loglog(sizes, np.median(plain_at_size, axis=1), "o-", label="KL(pi_k || pi_k+1): the M-step's direction")
ax.loglog(sizes, np.median(plain_forward, axis=1), "s-", label="KL(pi_k+1 || pi_k): step 1's direction")
ax.axhline(np.median(limit_kl), color="tab:red", ls="--", label="N -> inf: KL(pi_k || pi*)")
ax.axhline(2.0, color="k", ls=":", label="epsilon = N -> inf: KL(pi* || pi_k)")
ax.set_ylim(1.0, None)  # the epsilon line would otherwise sit on the bottom axis
ax.set(
    xlabel="rollouts per update N",
    ylabel="KL of the plain update [nats]",
    title="plain eREPS (medians over draws), n = 21, smooth returns, eps = 2",
)
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## 6. The juggling connection: ties at the 10 s cap
#
# The juggling return is the juggling time capped at 10 s. Once the policy is good, several rollouts of
# an episode juggle the full 10 s and **tie at the best return**. With $k$ ties of $N = 25$ and
# $\epsilon = 2$, Section 2 says: for $k \ge 4$ there is no minimiser, $\eta^* = 0$, and the weights are
# uniform over the $k$ rollouts at the cap. Step 1 then no longer ranks anything: a rollout that dropped
# a ball at 9.9 s counts as little as one that dropped it at 0.5 s. The update **averages the successful
# rollouts** ($\mu_s$ is their mean, $S$ their scatter), and only $\xi$ (the KL bound of step 2) keeps
# the new policy from jumping onto them.
#
# The committed run of seed 0 shows it: from the first episode with four rollouts at the cap on,
# $\eta^* = 0$ and the effective sample size is the number of successes. The cell also redoes one such
# update from the committed files.

# %%
history = [EREPS.load(RUN.learner_file(k)) for k in range(20)]
at_cap, eta_star, xi_star, ess = [], [], [], []
for k, learner in enumerate(history):
    record = learner.history[-1]
    rollouts = np.load(RUN.episode_file(k))
    at_cap.append(int(np.sum(rollouts["returns"] >= 10.0)))
    eta_star.append(record["eta"])
    xi_star.append(record["xi"])
    ess.append(record["ess"])
print("rollouts at the cap:", at_cap)
print("eta* [s]:           ", np.round(eta_star, 3).tolist())
checks(
    "eta* = 0 exactly in the episodes with 4 or more rollouts at the cap (log(25/k) <= 2), and ESS = k there",
    all((eta == 0.0) == (k >= 4) for eta, k in zip(eta_star, at_cap, strict=True))
    and all(abs(e - k) < 1e-9 for e, k, eta in zip(ess, at_cap, eta_star, strict=True) if eta == 0.0),
    f"eta* = 0 from episode {1 + next(i for i, e in enumerate(eta_star) if e == 0.0)} on",
)
k = next(i for i, e in enumerate(eta_star) if e == 0.0)  # the first such episode
rollouts = np.load(RUN.episode_file(k))
previous = history[k - 1]
redone = ereps.update(
    rollouts["thetas"], rollouts["returns"], previous.mean, None, 2.0, cov_chol=previous.chol
)
successes = rollouts["returns"] >= 10.0
scale = np.sqrt(np.diag(previous.cov))
checks(
    f"episode {k + 1} redone: weights uniform over the {successes.sum()} successes, mu_s is their mean, KL = eps, and (reproducibility: the committed files came from this code) the committed next mean is reproduced",
    np.allclose(redone.weights[successes], 1.0 / successes.sum(), rtol=1e-14, atol=0)
    and np.all(redone.weights[~successes] == 0.0)
    and np.allclose(
        redone.weights @ rollouts["thetas"], rollouts["thetas"][successes].mean(axis=0), rtol=1e-12, atol=0
    )
    and abs(redone.kl - 2.0) < 1e-12
    and np.max(np.abs(redone.mean - history[k].mean) / scale) < 1e-9,
    f"xi* = {redone.xi:.4f}; |mean - committed mean| / old std = {np.max(np.abs(redone.mean - history[k].mean) / scale):.1e} (limit 1e-9)",
)
fig, ax = plt.subplots(figsize=(7, 3.2))
episodes = np.arange(1, 21)
ax.bar(episodes, at_cap, color="tab:green", alpha=0.5, label="rollouts at the 10 s cap (k)")
ax.axhline(25 * math.exp(-2.0), color="tab:green", ls=":", label="k = 25 e^-2: eta* = 0 above")
ax.set(xlabel="episode", ylabel="rollouts", title="seed 0: the update averages the successes once k >= 4")
twin = ax.twinx()
twin.plot(episodes, eta_star, "o-", color="tab:blue", label="eta* [s]")
twin.plot(episodes, xi_star, "s-", color="tab:red", label="xi*")
twin.set_ylabel("eta* [s], xi*")
handles = [h for a in (ax, twin) for h in a.get_legend_handles_labels()[0]]
ax.legend(handles, [h.get_label() for h in handles], fontsize=8, loc="upper left", bbox_to_anchor=(1.12, 1.0))
plt.show()

# %% [markdown]
# ## 7. Exercises
#
# **1.** Show that the dual without the $1/N$, $\eta\epsilon + \eta\log\sum_i e^{R_i/\eta}$, has no
# minimiser for any $\epsilon > 0$, and say what its weights become.
#
# <details><summary>Solution</summary>
#
# It equals $g(\eta) + \eta\log N$, so its derivative is $\epsilon + \log N - \mathrm{KL}(w_\eta\|u)$.
# $\mathrm{KL}(w\|u) = \sum_iw_i\log(Nw_i) \le \log N$ for every weight vector (equality only with all weight
# on one sample), so the derivative is positive: the dual decreases towards $\eta\to0$, where all weight goes
# to the best rollout (uniform over the tied best, if several). The missing $1/N$ is a missing $\log N$ in the
# bound. Checked in 2.2.
# </details>
#
# **2.** Show that the bounded M-step is the Gaussian with the mean and covariance of the mixture
# $\big(\sum_iw_i\delta_{\theta_i} + \xi\pi_k\big)/(1+\xi)$, and use it to write $\Sigma(\xi)$ without the
# scatter about the new mean.
#
# <details><summary>Solution</summary>
#
# $\xi(\epsilon - \mathrm{KL}(\pi_k\|\mathcal N)) = \xi\,\mathbb E_{\pi_k}\log\mathcal N + \text{const}$,
# so $L = \sum_iw_i\log\mathcal N(\theta_i) + \xi\,\mathbb E_{\pi_k}\log\mathcal N + \text{const} =
# (1+\xi)\mathbb E_m\log\mathcal N + \text{const}$, maximised by matching the mixture's first two moments.
# Its mean is $(\mu_s + \xi\mu_k)/(1+\xi)$; its covariance, with $\Delta = \mu_s - \mu_k$, is
# $\frac{S(\mu_s) + \xi\Sigma_k}{1+\xi} + \frac{\xi}{(1+\xi)^2}\Delta\Delta^T$ (law of total variance
# over the two components). Checked in 3.2 (`derivation.mixture_moments`).
# </details>
#
# **3.** In an episode with $k$ rollouts at the cap and $N = 25$, $\epsilon = 2$: for which $k$ is
# $\eta^* = 0$? What are then the weights, their effective sample size and $\mathrm{KL}(w\|u)$?
#
# <details><summary>Solution</summary>
#
# $\eta^* = 0$ iff $\log(N/k) \le \epsilon$, i.e. $k \ge Ne^{-\epsilon} = 3.38$: $k \ge 4$. The weights
# are $1/k$ on the $k$ successes and 0 elsewhere, the effective sample size is $1/\sum_iw_i^2 = k$, and
# $\mathrm{KL}(w\|u) = \log(N/k) \le \epsilon$ (step 1's bound is then slack). Checked in 2.2 and 6.
# </details>
#
# **4.** For $\pi_k = \mathcal N(0, 1)$ in one dimension and $\pi^* = \mathcal N(0, s^2)$, compute both
# KLs and show that $\mathrm{KL}(\pi_k\|\pi^*) > \mathrm{KL}(\pi^*\|\pi_k)$ for $s < 1$. Which one does
# the M-step bound, and what does that mean for plain eREPS with many rollouts?
#
# <details><summary>Solution</summary>
#
# $2\mathrm{KL}(\pi^*\|\pi_k) = s^2 - 1 - \log s^2$ and $2\mathrm{KL}(\pi_k\|\pi^*) = s^{-2} - 1 +
# \log s^2$. With $x = s^{-2} > 1$ the difference is $x - 1/x - 2\log x$, which is 0 at $x = 1$ with
# derivative $1 + 1/x^2 - 2/x = (1 - 1/x)^2 > 0$: positive for $x > 1$. Step 1 bounds
# $\mathrm{KL}(\pi^*\|\pi_k)$; the M-step bounds $\mathrm{KL}(\pi_k\|\pi_{k+1})$. A reweighting that
# narrows the policy meets the first bound and exceeds the second, however many rollouts there are
# (Section 5.1); to second order in the step the two agree.
# </details>
#
# ## References
#
# * [ploeger2020] K. Ploeger, M. Lutter, J. Peters, "High Acceleration Reinforcement Learning for
#   Real-World Juggling with Binary Rewards", CoRL 2020: Sec. 4.1 (splines), Sec. 4.2 and App. A (eREPS).
# * [peters2010] J. Peters, K. Mülling, Y. Altün, "Relative Entropy Policy Search", AAAI 2010.
# * [deisenroth2013] M. P. Deisenroth, G. Neumann, J. Peters, "A Survey on Policy Search for Robotics",
#   Foundations and Trends in Robotics 2(1-2), 2013, Sec. 2 (model-free policy search, whose policy updates
#   include the information-theoretic ones of episodic REPS).
# * [abdolmaleki2017] A. Abdolmaleki, B. Price, N. Lau, L. P. Reis, G. Neumann, "Deriving and Improving
#   CMA-ES with Information Geometric Trust Regions", GECCO 2017 (the KL-bounded Gaussian fit in closed form).
# * [boyd2004] S. Boyd, L. Vandenberghe, "Convex Optimization", Cambridge University Press 2004,
#   Sec. 5.2.3 (Slater's condition) and 3.2.6 (perspective).
# * [kish1965] L. Kish, "Survey Sampling", Wiley 1965 (the effective sample size $1/\sum_iw_i^2$).
#
# ## Summary of the checks

# %%
checks.assert_all()
