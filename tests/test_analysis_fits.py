"""Fits recover known parameters from synthetic samples, with honest uncertainties."""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest

from taichi_shrink.analysis.fits import (compare_cutoff_powerlaw_lognormal, fit_cutoff_powerlaw,
                                         fit_gamma, fit_lognormal, sample_cutoff_powerlaw,
                                         upper_gamma)
from taichi_shrink.errors import ParameterError


# ------------------------------------------------------------------ log-normal
def test_lognormal_recovers_mu_sigma_within_2_percent():
    mu, sigma = 1.5, 0.6
    x = np.random.default_rng(11).lognormal(mu, sigma, 10_000)
    f = fit_lognormal(x)
    assert abs(f.mu - mu) < 0.02 * mu
    assert abs(f.sigma - sigma) < 0.02 * sigma
    # the MLE is the mean and (ddof = 0) deviation of log x; errors are sigma/sqrt(n), sigma/sqrt(2n)
    assert f.mu == pytest.approx(np.log(x).mean(), rel=1e-6)
    assert f.sigma == pytest.approx(np.log(x).std(), rel=1e-5)
    assert f.mu_err == pytest.approx(f.sigma / 100, rel=1e-12)
    assert f.sigma_err == pytest.approx(f.sigma / np.sqrt(20_000), rel=1e-12)
    assert abs(f.mu - mu) < 4 * f.mu_err and abs(f.sigma - sigma) < 4 * f.sigma_err


def test_truncated_lognormal_above_a_cutoff():
    mu, sigma = 1.0, 0.8
    x = np.random.default_rng(12).lognormal(mu, sigma, 20_000)
    f = fit_lognormal(x, xmin=2.0, n_bootstrap=100)
    assert f.n == np.count_nonzero(x >= 2.0)
    assert abs(f.mu - mu) < 4 * f.mu_err and abs(f.sigma - sigma) < 4 * f.sigma_err
    assert 0 < f.mu_err < 0.05 and 0 < f.sigma_err < 0.05
    # the truncated density integrates to one above xmin
    grid = np.logspace(np.log10(2.0), 4, 20001)
    assert np.trapezoid(f.pdf(grid), grid) == pytest.approx(1.0, rel=1e-3)


# --------------------------------------------------------- cutoff power law
TAU, MC, XMIN = 1.3, 20.0, 1.0


def test_cutoff_powerlaw_recovers_tau_and_mc():
    x = sample_cutoff_powerlaw(10_000, TAU, MC, XMIN, np.random.default_rng(21))
    f = fit_cutoff_powerlaw(x, XMIN, n_bootstrap=200, seed=1)
    assert f.n_tail == 10_000 and f.xmin == XMIN
    assert abs(f.tau - TAU) < 0.05
    assert abs(f.m_c / MC - 1) < 0.10
    assert 0.005 < f.tau_err < 0.05 and 0.01 * MC < f.m_c_err < 0.1 * MC
    assert abs(f.tau - TAU) < 3 * f.tau_err and abs(f.m_c - MC) < 3 * f.m_c_err


def test_cutoff_powerlaw_is_unbiased_and_bootstrap_errors_match_the_spread():
    """30 independent samples: mean estimates on target, bootstrap error ≈ sample-to-sample spread."""
    est = np.array([(f.tau, f.m_c) for f in (
        fit_cutoff_powerlaw(sample_cutoff_powerlaw(10_000, TAU, MC, XMIN, np.random.default_rng(100 + k)),
                            XMIN, n_bootstrap=0) for k in range(30))])
    spread_tau, spread_mc = est[:, 0].std(ddof=1), est[:, 1].std(ddof=1)
    assert abs(est[:, 0].mean() - TAU) < 4 * spread_tau / np.sqrt(30)
    assert abs(est[:, 1].mean() - MC) < 4 * spread_mc / np.sqrt(30)
    f = fit_cutoff_powerlaw(sample_cutoff_powerlaw(10_000, TAU, MC, XMIN, np.random.default_rng(7)),
                            XMIN, n_bootstrap=300, seed=3)
    assert f.tau_err == pytest.approx(spread_tau, rel=0.35)
    assert f.m_c_err == pytest.approx(spread_mc, rel=0.35)


def test_cutoff_powerlaw_above_a_lower_cutoff_and_density_normalised():
    # only the tail above xmin follows the law: values below are junk that must be ignored
    rng = np.random.default_rng(31)
    tail = sample_cutoff_powerlaw(10_000, 1.8, 40.0, 3.0, rng)
    x = np.concatenate([tail, rng.uniform(0.1, 3.0, 5000)])
    f = fit_cutoff_powerlaw(x, 3.0, n_bootstrap=50)
    assert f.n_tail == 10_000 + np.count_nonzero(x[10_000:] >= 3.0)
    assert abs(f.tau - 1.8) < 0.05 and abs(f.m_c / 40 - 1) < 0.2
    grid = np.logspace(np.log10(3.0), np.log10(3000.0), 40001)
    assert np.trapezoid(f.pdf(grid), grid) == pytest.approx(1.0, rel=1e-3)


def test_cutoff_powerlaw_agrees_with_the_powerlaw_package():
    powerlaw = pytest.importorskip("powerlaw")
    x = sample_cutoff_powerlaw(3000, TAU, MC, XMIN, np.random.default_rng(5))
    ref = powerlaw.Fit(x, xmin=XMIN, verbose=0).truncated_power_law
    f = fit_cutoff_powerlaw(x, XMIN, n_bootstrap=0)
    assert f.tau == pytest.approx(ref.alpha, abs=2e-3)
    assert f.m_c == pytest.approx(1 / ref.Lambda, rel=5e-3)
    assert f.loglikelihood == pytest.approx(ref.loglikelihood, rel=1e-6)


@pytest.mark.parametrize("s", [-3.7, -2.0, -1.3, -1.0, -0.5, -1e-12, 0.0, 0.3, 0.5, 1.0, 2.2])
def test_upper_gamma_against_mpmath(s):
    for z in (1e-4, 0.05, 1.0, 1.5, 5.0, 40.0, 300.0):
        assert upper_gamma(s, z) == pytest.approx(float(mpmath.gammainc(s, z)), rel=1e-10)


# ---------------------------------------------------------------- comparison
def test_likelihood_ratio_prefers_the_true_law():
    rng = np.random.default_rng(41)
    x = sample_cutoff_powerlaw(5000, 1.5, 30.0, 1.0, rng)
    c = compare_cutoff_powerlaw_lognormal(x, 1.0)
    assert c.R > 0 and c.p < 0.01 and c.preferred == "cutoff power law"
    # powerlaw's own Vuong statistic: R / sqrt(n var)
    d = c.cutoff_powerlaw.logpdf(x) - c.lognormal.logpdf(x)
    assert c.R == pytest.approx(d.sum(), rel=1e-10)
    assert c.R_normalized == pytest.approx(d.sum() / np.sqrt(len(x) * d.var()), rel=1e-10)
    y = rng.lognormal(2.0, 0.7, 5000)
    c2 = compare_cutoff_powerlaw_lognormal(y, 2.0)
    assert c2.R < 0 and c2.p < 0.01 and c2.preferred == "log-normal"


def test_clauset_xmin_is_in_the_data_range():
    x = sample_cutoff_powerlaw(2000, 2.0, 1e4, 1.0, np.random.default_rng(2))
    f = fit_cutoff_powerlaw(x, "clauset", n_bootstrap=0)
    assert x.min() <= f.xmin < np.quantile(x, 0.9)
    assert abs(f.tau - 2.0) < 0.15


# --------------------------------------------------------------------- gamma
def test_gamma_from_noisy_synthetic_data():
    gamma, amp = 0.8, 5.0
    delta = np.linspace(0.1, 1.0, 10)
    rng = np.random.default_rng(51)
    rel = 0.05
    m = amp * delta ** -gamma * (1 + rel * rng.standard_normal(len(delta)))
    f = fit_gamma(delta, m, rel * m)
    assert abs(f.gamma - gamma) < 3 * f.gamma_err
    assert 0.01 < f.gamma_err < 0.1
    assert abs(f.amplitude - amp) < 3 * f.amplitude_err
    assert f.dof == 8 and f.chi2 < 25
    g = fit_gamma(delta, m)                       # errors from the scatter
    assert abs(g.gamma - gamma) < 3 * g.gamma_err and not g.absolute_errors
    np.testing.assert_allclose(f(delta), f.amplitude * delta ** -f.gamma)


def test_gamma_exact_without_noise_and_bad_input():
    d = np.array([0.2, 0.4, 0.8])
    f = fit_gamma(d, 3.0 * d ** -1.25)
    assert f.gamma == pytest.approx(1.25, rel=1e-9) and f.amplitude == pytest.approx(3.0, rel=1e-9)
    with pytest.raises(ParameterError, match="delta = 0"):
        fit_gamma([0.0, 0.5, 1.0], [1, 2, 3])
    with pytest.raises(ParameterError):
        fit_cutoff_powerlaw([1.0, -2.0, 3.0])
    with pytest.raises(ParameterError, match="at least 10"):
        fit_cutoff_powerlaw(np.arange(1.0, 30.0), xmin=25.0)
    assert math.isfinite(fit_lognormal([1.0, 2.0, 4.0]).mu)
