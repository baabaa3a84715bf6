"""Fits of fragment mass distributions and of max M_av(δ), with uncertainties (MODEL §7).

* :func:`fit_lognormal` — log-normal μ, σ by maximum likelihood (``scipy.stats.lognorm``
  for the whole sample; above a lower cutoff the truncated log-normal is fitted).
* :func:`fit_cutoff_powerlaw` — p(m) ∝ m^−τ e^(−m/m_c) for m ≥ m_min by maximum likelihood,
  with bootstrap errors. The likelihood depends on the data only through n, Σ log m and
  Σ m, so every bootstrap refit costs microseconds; its normalisation
  ∫_{m_min}^∞ m^−τ e^(−m/m_c) dm = m_c^(1−τ) Γ(1−τ, m_min/m_c) uses
  :func:`upper_gamma`, valid for negative first argument. The estimates agree with the
  ``powerlaw`` package's ``Fit(...).truncated_power_law`` (tested), which takes ~1.7 s per
  fit of 10⁴ values (an mpmath incomplete gamma per data point, against ~7 ms here) and so
  cannot be bootstrapped in practice.
* :func:`compare_cutoff_powerlaw_lognormal` — Vuong's normalised log-likelihood ratio of
  the two fits on the same tail, with its p-value, computed by the ``powerlaw`` package
  (``powerlaw.loglikelihood_ratio``, Clauset, Shalizi & Newman 2009). The lower cutoff can
  be the package's Kolmogorov–Smirnov choice (``xmin="clauset"``).
* :func:`fit_gamma` — the exponent γ of max M_av ∝ δ^−γ, by weighted least squares in
  log–log (``scipy.optimize.curve_fit``), with its standard error.

Masses may be in any unit (the analysis uses m0); m_c and m_min come out in the same unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize, special, stats

from ..errors import ParameterError

__all__ = ["LogNormalFit", "CutoffPowerLawFit", "LikelihoodComparison", "GammaFit",
           "fit_lognormal", "fit_cutoff_powerlaw", "compare_cutoff_powerlaw_lognormal",
           "fit_gamma", "upper_gamma", "log_upper_gamma", "sample_cutoff_powerlaw",
           "clauset_xmin"]


# ------------------------------------------------------------------ data checks
def _positive_sample(masses: Any, name: str = "masses") -> np.ndarray:
    try:
        x = np.asarray(masses, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(f"parameter {name!r} must hold finite positive values, got {masses!r}") from None
    if not np.all(np.isfinite(x)) or (len(x) and x.min() <= 0):
        raise ParameterError(f"parameter {name!r} must hold finite positive values")
    return x


def _count(name: str, value: Any, lo: int = 0) -> int:
    """An integer >= ``lo`` (bootstrap resamples, sample sizes); bools and floats refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ParameterError(f"parameter {name!r} = {value!r} is out of range; allowed: an integer >= {lo}")
    return int(value)


def _seed(seed: Any) -> int:
    return _count("seed", seed, 0)


def _finite(name: str, value: Any, *, positive: bool = False) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not ok or not math.isfinite(value) or (positive and not value > 0):
        raise ParameterError(f"parameter {name!r} = {value!r} is out of range; allowed: a finite number"
                             f"{' > 0' if positive else ''}")
    return float(value)


def _distinct(t: np.ndarray, what: str) -> None:
    if len(t) and t.min() == t.max():
        raise ParameterError(f"all {len(t)} values fitted equal {t[0]:g}; {what} needs at least 2 different values")


def _tail(x: np.ndarray, xmin: float | str | None) -> tuple[np.ndarray, float]:
    if xmin is None:
        if len(x) == 0:
            raise ParameterError("parameter 'masses' is empty; a fit needs data")
        xmin = float(x.min())
    elif isinstance(xmin, str):
        if xmin != "clauset":
            raise ParameterError(f"parameter 'xmin' = {xmin!r} is not allowed; give a number, None or 'clauset'")
        if len(x) < 10:
            raise ParameterError(f"only {len(x)} values given; xmin = 'clauset' and a fit need at least 10")
        xmin = clauset_xmin(x)
    elif isinstance(xmin, (bool, np.bool_)) or not isinstance(xmin, (int, float, np.integer, np.floating)):
        raise ParameterError(f"parameter 'xmin' = {xmin!r} is not allowed; give a number, None or 'clauset'")
    xmin = float(xmin)
    if not (xmin > 0 and np.isfinite(xmin)):
        raise ParameterError(f"parameter 'xmin' = {xmin!r} is out of range; allowed: xmin > 0")
    t = x[x >= xmin]
    if len(t) < 10:
        raise ParameterError(f"only {len(t)} values lie at or above xmin = {xmin:g}; a fit needs at least 10")
    return t, xmin


def clauset_xmin(masses: Any) -> float:
    """The lower cutoff that minimises the Kolmogorov–Smirnov distance of a pure power-law
    fit (Clauset et al. 2009), as chosen by ``powerlaw.Fit``."""
    import warnings

    import powerlaw  # imported lazily: it is slow to import
    with warnings.catch_warnings():
        # powerlaw 2.0 warns about its own internal use of a deprecated property
        warnings.simplefilter("ignore", DeprecationWarning)
        return float(powerlaw.Fit(_positive_sample(masses), verbose=0).xmin)


# ------------------------------------------------------------ incomplete gamma
def upper_gamma(s: float, z: float) -> float:
    """Γ(s, z) = ∫_z^∞ t^(s−1) e^(−t) dt for any real s and z > 0.

    scipy's ``gammaincc`` needs s > 0; for s ≤ 0 the recurrence
    Γ(s, z) = (Γ(s+1, z) − z^s e^(−z)) / s is run down from s + k ∈ (0.5, 1.5]
    (Γ(0, z) = E1(z) where a step lands on 0); for z > max(1.5, s + 1) its continued
    fraction is used. Relative accuracy ~1e-12 (tested against mpmath).
    """
    return math.exp(log_upper_gamma(s, z))


def log_upper_gamma(s: float, z: float) -> float:
    """log Γ(s, z), see :func:`upper_gamma`."""
    s, z = float(s), float(z)
    if not z > 0:
        raise ParameterError(f"upper_gamma needs z > 0, got z={z!r}")
    if z > max(1.5, s + 1.0):
        return _log_upper_gamma_cf(s, z)
    if s > 0.5:
        return float(special.gammaln(s) + math.log(special.gammaincc(s, z)))
    # scaled G(a) = Γ(a, z) e^z, run down from a0 = s + k in (0.5, 1.5]; for z <= 1.5
    # the term z^a dominates, so the recurrence does not cancel
    k = int(math.ceil(0.5 - s))
    a = s + k
    g = math.exp(special.gammaln(a) + z) * special.gammaincc(a, z)
    for _ in range(k):
        a -= 1.0
        if abs(a) < 1e-9:
            g = special.exp1(z) * math.exp(z)       # Γ(0, z) e^z
        else:
            g = (g - z ** a) / a
    if not g > 0:
        raise FloatingPointError(f"upper_gamma({s}, {z}) lost precision")
    return math.log(g) - z


def _log_upper_gamma_cf(s: float, z: float) -> float:
    """log Γ(s, z) from its continued fraction (modified Lentz; any real s, z > s + 1):
    Γ(s, z) = e^(−z) z^s / (z + 1 − s − 1(1 − s)/(z + 3 − s − 2(2 − s)/(z + 5 − s − …)))."""
    tiny = 1e-300
    b = z + 1.0 - s
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 500):
        an = -i * (i - s)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return -z + s * math.log(z) + math.log(h)


# ------------------------------------------------------------------- log-normal
@dataclass(frozen=True)
class LogNormalFit:
    """Maximum-likelihood log-normal fit: log m ~ N(μ, σ²), truncated at ``xmin`` if given."""

    mu: float
    sigma: float
    mu_err: float
    sigma_err: float
    n: int                           #: values fitted (those ≥ xmin)
    xmin: float | None               #: lower cutoff, None for the whole sample
    loglikelihood: float

    def logpdf(self, m: Any) -> np.ndarray:
        """log p(m) of the fitted (truncated) density."""
        m = np.asarray(m, dtype=float)
        lp = stats.lognorm.logpdf(m, self.sigma, scale=math.exp(self.mu))
        if self.xmin is not None:
            lp = lp - stats.norm.logsf((math.log(self.xmin) - self.mu) / self.sigma)
            lp = np.where(m >= self.xmin, lp, -np.inf)
        return lp

    def pdf(self, m: Any) -> np.ndarray:
        return np.exp(self.logpdf(m))


def _trunc_lognormal_nll(theta, n, sy, syy, lx):
    mu, lsig = theta
    sig = math.exp(lsig)
    # −ℓ/n = mean(y) + log σ + ½log 2π + mean((y−μ)²)/(2σ²) + log S((log xmin − μ)/σ)
    my, myy = sy / n, syy / n
    quad = myy - 2 * mu * my + mu * mu
    return my + lsig + 0.5 * math.log(2 * math.pi) + quad / (2 * sig * sig) + stats.norm.logsf((lx - mu) / sig)


def _fit_trunc_lognormal(n, sy, syy, lx, start):
    res = optimize.minimize(_trunc_lognormal_nll, start, args=(n, sy, syy, lx), method="Nelder-Mead",
                            options={"xatol": 1e-9, "fatol": 1e-13, "maxiter": 4000})
    return float(res.x[0]), float(math.exp(res.x[1])), float(-res.fun * n)


def fit_lognormal(masses: Any, xmin: float | str | None = None, *, n_bootstrap: int = 200,
                  seed: int = 0) -> LogNormalFit:
    """Log-normal fit by maximum likelihood.

    Parameters
    ----------
    masses : positive values (e.g. fragment masses [m0])
    xmin : None for the whole sample (``scipy.stats.lognorm.fit`` with loc = 0; errors
        σ/√n and σ/√(2n), the exact asymptotic ones); a number or ``"clauset"`` to fit the
        log-normal truncated below xmin (errors from ``n_bootstrap`` resamples).
    """
    x = _positive_sample(masses)
    n_bootstrap, seed = _count("n_bootstrap", n_bootstrap), _seed(seed)
    if xmin is None:
        if len(x) < 2:
            raise ParameterError("a log-normal fit needs at least 2 values")
        _distinct(x, "a log-normal fit")
        shape, _loc, scale = stats.lognorm.fit(x, floc=0)
        mu, sig, n = float(np.log(scale)), float(shape), len(x)
        ll = float(np.sum(stats.lognorm.logpdf(x, shape, scale=scale)))
        return LogNormalFit(mu=mu, sigma=sig, mu_err=sig / math.sqrt(n),
                            sigma_err=sig / math.sqrt(2 * n), n=n, xmin=None, loglikelihood=ll)
    t, xm = _tail(x, xmin)
    _distinct(t, "a log-normal fit")
    y = np.log(t)
    n, lx = len(t), math.log(xm)
    start = (float(y.mean()), math.log(max(float(y.std()), 1e-3)))
    mu, sig, ll = _fit_trunc_lognormal(n, y.sum(), (y * y).sum(), lx, start)
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(int(n_bootstrap)):
        yb = y[rng.integers(0, n, n)]
        boots.append(_fit_trunc_lognormal(n, yb.sum(), (yb * yb).sum(), lx, (mu, math.log(sig)))[:2])
    b = np.array(boots) if len(boots) > 1 else np.full((2, 2), np.nan)   # < 2 resamples: NaN errors
    return LogNormalFit(mu=mu, sigma=sig, mu_err=float(np.std(b[:, 0], ddof=1)),
                        sigma_err=float(np.std(b[:, 1], ddof=1)), n=n, xmin=xm, loglikelihood=ll)


# ------------------------------------------------------ power law with cutoff
@dataclass(frozen=True)
class CutoffPowerLawFit:
    """Maximum-likelihood fit of p(m) ∝ m^−τ e^(−m/m_c), m ≥ xmin; errors from bootstrap."""

    tau: float
    m_c: float
    tau_err: float
    m_c_err: float
    xmin: float
    n_tail: int
    loglikelihood: float
    n_bootstrap: int
    bootstrap_tau: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    bootstrap_m_c: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def logpdf(self, m: Any) -> np.ndarray:
        """log p(m) of the fitted density (−inf below xmin)."""
        m = np.asarray(m, dtype=float)
        logz = _cpl_logz(self.tau, self.m_c, self.xmin)
        with np.errstate(divide="ignore"):
            lp = -self.tau * np.log(m) - m / self.m_c - logz
        return np.where(m >= self.xmin, lp, -np.inf)

    def pdf(self, m: Any) -> np.ndarray:
        return np.exp(self.logpdf(m))


def _cpl_logz(tau: float, mc: float, xmin: float) -> float:
    return (1.0 - tau) * math.log(mc) + log_upper_gamma(1.0 - tau, xmin / mc)


def _cpl_nll(theta, mlog, mx, xmin):
    tau, lmc = theta
    mc = math.exp(lmc)
    try:
        return tau * mlog + mx / mc + _cpl_logz(tau, mc, xmin)
    except (FloatingPointError, ValueError, OverflowError):
        return 1e300


def _fit_cpl(mlog: float, mx: float, xmin: float, start, bounds):
    res = optimize.minimize(_cpl_nll, start, args=(mlog, mx, xmin), method="Nelder-Mead",
                            bounds=bounds, options={"xatol": 1e-9, "fatol": 1e-14, "maxiter": 4000})
    return float(res.x[0]), float(math.exp(res.x[1])), float(res.fun)


def fit_cutoff_powerlaw(masses: Any, xmin: float | str | None = None, *, n_bootstrap: int = 200,
                        seed: int = 0) -> CutoffPowerLawFit:
    """Fit p(m) ∝ m^−τ e^(−m/m_c) to the values m ≥ xmin by maximum likelihood.

    Parameters
    ----------
    masses : positive values (e.g. fragment masses [m0])
    xmin : lower cutoff [same unit]; None: the smallest value; ``"clauset"``: the
        Kolmogorov–Smirnov choice of the ``powerlaw`` package (pure power law).
    n_bootstrap : resamples of the tail (with replacement) for the standard errors of τ and
        m_c (their sample standard deviations); 0 gives NaN errors.
    seed : random seed of the resampling.
    """
    x = _positive_sample(masses)
    n_bootstrap, seed = _count("n_bootstrap", n_bootstrap), _seed(seed)
    t, xm = _tail(x, xmin)
    _distinct(t, "a cutoff power-law fit")
    n = len(t)
    logt = np.log(t)
    mlog, mx = float(logt.mean()), float(t.mean())
    tau0 = 1.0 + 1.0 / max(mlog - math.log(xm), 1e-6)          # Hill estimate, no cutoff
    tau0 = min(max(tau0, 0.2), 4.0)
    mc0 = max(mx, 2.0 * xm)
    hi = math.log(float(t.max()) * 1e6)
    bounds = [(-3.0, 8.0), (math.log(xm) - 12.0, hi)]
    tau, mc, nll = _fit_cpl(mlog, mx, xm, (tau0, math.log(mc0)), bounds)
    # restart from the optimum to polish (Nelder-Mead's simplex may stop early)
    tau, mc, nll = _fit_cpl(mlog, mx, xm, (tau, math.log(mc)), bounds)
    rng = np.random.default_rng(seed)
    bt, bm = np.empty(int(n_bootstrap)), np.empty(int(n_bootstrap))
    for k in range(int(n_bootstrap)):
        idx = rng.integers(0, n, n)
        bt[k], bm[k], _ = _fit_cpl(float(logt[idx].mean()), float(t[idx].mean()), xm,
                                   (tau, math.log(mc)), bounds)
    err = (lambda a: float(np.std(a, ddof=1)) if len(a) > 1 else float("nan"))
    return CutoffPowerLawFit(tau=tau, m_c=mc, tau_err=err(bt), m_c_err=err(bm), xmin=xm, n_tail=n,
                             loglikelihood=-nll * n, n_bootstrap=int(n_bootstrap),
                             bootstrap_tau=bt, bootstrap_m_c=bm)


def sample_cutoff_powerlaw(n: int, tau: float, m_c: float, xmin: float = 1.0,
                           rng: np.random.Generator | None = None) -> np.ndarray:
    """``n`` exact random values of p(m) ∝ m^−τ e^(−m/m_c), m ≥ xmin, by rejection
    (a pure power law proposal thinned by e^(−(m−xmin)/m_c) for τ > 1, an exponential
    proposal thinned by (m/xmin)^−τ otherwise)."""
    n = _count("n", n)
    tau = _finite("tau", tau)
    m_c = _finite("m_c", m_c, positive=True)
    xmin = _finite("xmin", xmin, positive=True)
    if n == 0:
        return np.zeros(0)
    rng = np.random.default_rng() if rng is None else rng
    out, have = [], 0
    while have < n:
        u = rng.random(2 * n + 16)
        if tau > 1:
            x = xmin * (1.0 - u) ** (-1.0 / (tau - 1.0))
            acc = np.exp(-(x - xmin) / m_c)
        else:
            x = xmin - m_c * np.log1p(-u)
            acc = (x / xmin) ** (-tau)
        keep = x[rng.random(len(x)) < acc]
        out.append(keep)
        have += len(keep)
    return np.concatenate(out)[:n]


# --------------------------------------------------------------- comparison
@dataclass(frozen=True)
class LikelihoodComparison:
    """Cutoff power law against log-normal on the same tail m ≥ xmin.

    ``R`` = Σ log p_cpl − Σ log p_ln (> 0 favours the cutoff power law), ``R_normalized``
    = R / √(n σ²) (Vuong), ``p`` the significance of its sign; ``preferred`` is
    ``"cutoff power law"``, ``"log-normal"`` or ``"undecided"`` (p above ``significance``).
    """

    R: float
    R_normalized: float
    p: float
    preferred: str
    xmin: float
    n_tail: int
    cutoff_powerlaw: CutoffPowerLawFit
    lognormal: LogNormalFit


def compare_cutoff_powerlaw_lognormal(masses: Any, xmin: float | str | None = None, *,
                                      significance: float = 0.1, n_bootstrap: int = 0,
                                      seed: int = 0) -> LikelihoodComparison:
    """Likelihood-ratio comparison of a cutoff power law and a log-normal fitted (both by
    maximum likelihood, both truncated at xmin) to the values m ≥ xmin."""
    import powerlaw  # lazily: slow import
    x = _positive_sample(masses)
    if not (isinstance(significance, (int, float, np.integer, np.floating))
            and not isinstance(significance, (bool, np.bool_)) and 0 < significance < 1):
        raise ParameterError(f"parameter 'significance' = {significance!r} is out of range; allowed: "
                             f"0 < significance < 1")
    n_bootstrap, seed = _count("n_bootstrap", n_bootstrap), _seed(seed)
    t, xm = _tail(x, xmin)
    cpl = fit_cutoff_powerlaw(t, xm, n_bootstrap=n_bootstrap, seed=seed)
    ln = fit_lognormal(t, xm, n_bootstrap=n_bootstrap, seed=seed)
    l1, l2 = cpl.logpdf(t), ln.logpdf(t)
    r, p = powerlaw.loglikelihood_ratio(l1.copy(), l2.copy(), nested=False, normalized_ratio=False)
    rn, _ = powerlaw.loglikelihood_ratio(l1.copy(), l2.copy(), nested=False, normalized_ratio=True)
    r, rn, p = float(r), float(rn), float(p)
    pref = "undecided" if p > significance else ("cutoff power law" if r > 0 else "log-normal")
    return LikelihoodComparison(R=r, R_normalized=rn, p=p, preferred=pref, xmin=xm, n_tail=len(t),
                                cutoff_powerlaw=cpl, lognormal=ln)


# ------------------------------------------------------------------- gamma
@dataclass(frozen=True)
class GammaFit:
    """max M_av = A δ^−γ fitted in log–log; errors are standard errors."""

    gamma: float
    gamma_err: float
    amplitude: float
    amplitude_err: float
    n_points: int
    chi2: float                     #: Σ residual² / σ² (σ = 1 without errors)
    dof: int
    absolute_errors: bool           #: True: errors from the given σ; False: scaled by the residuals

    def __call__(self, delta: Any) -> np.ndarray:
        return self.amplitude * np.asarray(delta, dtype=float) ** (-self.gamma)


def fit_gamma(delta: Any, M_max: Any, M_max_err: Any = None) -> GammaFit:
    """Exponent γ of max M_av ∝ δ^−γ by (weighted) least squares on log M = log A − γ log δ.

    Parameters
    ----------
    delta : (n,) strength disorder, > 0 (δ = 0 cannot enter a power law)
    M_max : (n,) max M_av for each δ, > 0 [m0]
    M_max_err : (n,) standard errors of M_max, optional. Given: σ_log = err / M and the
        parameter errors are absolute; not given: unweighted, errors scaled by the scatter
        (needs n ≥ 3).
    """
    try:
        d = np.asarray(delta, dtype=float).ravel()
        m = np.asarray(M_max, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(f"parameters 'delta' = {delta!r} and 'M_max' = {M_max!r} must hold numbers") from None
    if d.shape != m.shape:
        raise ParameterError(f"'delta' and 'M_max' must have the same length, got {d.shape} and {m.shape}")
    if not (np.all(np.isfinite(d)) and np.all(d > 0)):
        raise ParameterError("parameter 'delta' must hold finite values > 0 for a power-law fit (drop delta = 0)")
    if not (np.all(np.isfinite(m)) and np.all(m > 0)):
        raise ParameterError("parameter 'M_max' must hold finite values > 0")
    x, y = np.log(d), np.log(m)
    if M_max_err is not None:
        try:
            e = np.asarray(M_max_err, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ParameterError(f"parameter 'M_max_err' = {M_max_err!r} must hold one finite value > 0 "
                                 f"per point") from None
        if e.shape != m.shape or not (np.all(np.isfinite(e)) and np.all(e > 0)):
            raise ParameterError("parameter 'M_max_err' must hold one finite value > 0 per point")
        sig, absolute = e / m, True
        if len(d) < 2:
            raise ParameterError("fitting gamma needs at least 2 values of delta")
    else:
        sig, absolute = None, False
        if len(d) < 3:
            raise ParameterError("fitting gamma without errors needs at least 3 values of delta")
    if len(np.unique(d)) < 2:
        raise ParameterError("fitting gamma needs at least 2 different values of delta")

    def model(xx, c, g):
        return c - g * xx

    g0 = -np.polyfit(x, y, 1)[0]
    popt, pcov = optimize.curve_fit(model, x, y, p0=(float(y.mean() + g0 * x.mean()), float(g0)),
                                    sigma=sig, absolute_sigma=absolute)
    c, g = (float(v) for v in popt)
    ce, ge = (float(v) for v in np.sqrt(np.diag(pcov)))
    res = (y - model(x, c, g)) / (sig if sig is not None else 1.0)
    a = math.exp(c)
    return GammaFit(gamma=g, gamma_err=ge, amplitude=a, amplitude_err=a * ce, n_points=len(d),
                    chi2=float(np.sum(res * res)), dof=len(d) - 2, absolute_errors=absolute)
