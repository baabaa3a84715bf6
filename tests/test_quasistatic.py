"""Quasi-static loading (MODEL.md §5) and the onset strain with strength disorder (MODEL.md
§4, §7), on small layers run with the default protocol.

One batch of six L = 12 samples (seeds 0–2, δ ∈ {0, 0.6}, `simulate_batch`: one system) is
run to ε = 0.03 (about half of the beams broken) at the default rate s = 0.5 /s, at s/2 and
at 20 s. Every other parameter keeps its default, as users run it: Δt = 2e-6 s, ζ = 1,
`elastic_speedup` = 1 (no fast-forwarded elastic stage).

- §4/§7: the onset strain ε_k of the default run equals the static linear prediction
  (tests/reference.py: the first beam whose exact criterion reaches 1 in the linear
  elastic field), with the per-beam thresholds drawn here with numpy from the documented
  rule, not read from the package.
- §5: halving s changes neither ε_k nor the mean n_b(ε); 20 s, clearly not quasi-static,
  breaks the same tolerances (the test has the power to fail).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import reference as ref
from taichi_shrink import Params
from taichi_shrink.lattice import build_lattice
from taichi_shrink.simulation import simulate_batch

L = 12
SEEDS = (0, 1, 2)
DELTAS = (0.0, 0.6)
UNTIL = 0.03                          # n_b(0.03) ~ 0.5: onset, first crack bursts and beyond
S = Params().strain_rate              # the default rate, 0.5 /s
FACTORS = (1.0, 0.5, 20.0)            # s, s/2, 20 s
GRID = np.linspace(0.0, UNTIL, 31)    # the strains n_b(eps) is compared at (spacing 1e-3)

# |eps_k(s) - eps_k(s/2)| per sample. A run reports the strain of the step of the first
# break, so eps_k is resolved to s dt = 1e-6 at s, and the dynamic lag moves it by an
# amount that grows with s. Measured on seeds 0-14, delta 0 and 0.6 (eps_k always later
# at the faster rate): 0.5-3.5e-6 (s/2), 2-7e-6 (2 s), 1e-5 to 1.4e-4 (20 s). 1e-5 is the
# README's claim ("the same to 1e-5 at every rate", s = 0.5 down to s/8, at L = 40).
ONSET_TOL = 1e-5
# mean n_b over the three seeds of one delta. One beam is 1/(3 x ~387) = 8.6e-4 of it, so
# 0.01 is ~12 beams out of the ~1160 of the three samples; benchmarks/quasistatic_L40.md
# finds the means of s and s/2 within 0.004 of each other at L = 40.
NB_TOL = 0.01
# At delta = 0 the layer breaks in crack bursts: a crack runs through the layer in a time
# T_b, during which the strain rises by s T_b, so halving s moves the strains of a burst by
# (s - s/2) T_b while its size stays. With T_b = 1.6 ms ~ 2 L / c (c = sqrt(E / rho) =
# 1.41e4 cm/s, L / c = 0.85 ms; a crack runs slower than the bar wave), that is a shift of
# W = 0.25 /s x 1.6 ms = 4e-4 in strain. Measured on seeds 0-14 at delta = 0: halving s moves
# the strain where 10 % of the beams are broken by -1e-4 to 3.3e-4. So n_b(eps) of one run
# is compared with the other's within a strain window +-W (a Levy-type band), and pointwise
# (W = 0) at delta = 0.6, where breaks are isolated. Pointwise at delta = 0, the means of 3
# differ by up to 0.0095-0.037 between s and s/2 (five seed triples; 0.016 for seeds 0-2):
# n_b inside a burst depends on s to first order at any rate, so a pointwise tolerance
# there measures the burst's slope, not quasi-staticity.
W = 4e-4


# ================================================================ helpers
def thresholds_from_seed(p, n_beams):
    """MODEL §4, drawn with numpy: eps_th and Theta_th of each beam independent and uniform
    on mean (1 -+ delta). The random numbers are the package's threshold stream
    (taichi_shrink.lattice.seed_streams / draw_thresholds): the second child of
    SeedSequence(seed), PCG64 via default_rng, one random((2, B)) call, row 0 for eps_th and
    row 1 for Theta_th."""
    rng = np.random.default_rng(np.random.SeedSequence(p.seed).spawn(2)[1])
    u = rng.random((2, n_beams))
    out = []
    for row, mean in zip(u, (p.eps_th, math.radians(p.theta_th))):
        lo, hi = mean * (1.0 - p.delta), mean * (1.0 + p.delta)
        out.append(lo + (hi - lo) * row)
    return out


def mean_nb(results, eps):
    """n_b(eps) = <N_broken / N_beams> over the samples (MODEL §7), from broken_at."""
    eps = np.asarray(eps, float)
    return np.mean([(r.broken_at[:, None] <= eps[None, :]).mean(axis=0) for r in results], axis=0)


def band_excess(a, b, w):
    """By how much (at most, over GRID) the n_b curve of run set ``a`` leaves the band
    [n_b^b(eps - w), n_b^b(eps + w)] of run set ``b``, and vice versa: 0 when each curve,
    shifted by at most w in strain, lies on the other (n_b is nondecreasing)."""
    ex = 0.0
    for x, y in ((a, b), (b, a)):
        nx = mean_nb(x, GRID)
        ex = max(ex, float(np.max(mean_nb(y, GRID - w) - nx)), float(np.max(nx - mean_nb(y, GRID + w))))
    return ex


# ================================================================ runs
@pytest.fixture(scope="module")
def runs(ti_f64):
    """The six samples at s, s/2 and 20 s: {factor: [RunResult, ...]} in the order of
    ``params`` (delta-major); each rate one batch (the batch shares strain_rate)."""
    params = [Params(L=L, delta=d, seed=s, until=UNTIL) for d in DELTAS for s in SEEDS]
    d = Params()
    assert (d.dt, d.zeta, d.elastic_speedup, d.protocol) == (2e-6, 1.0, 1.0, "rate")  # the stated defaults
    out = {f: simulate_batch([p.replace(strain_rate=f * S) for p in params]) for f in FACTORS}
    for f, rs in out.items():
        assert all(abs(r.steps - UNTIL / (f * S * d.dt)) <= 1 for r in rs), f  # no fast stage
    return {"params": params, "res": out}


def _by_delta(runs, delta, factor):
    return [r for p, r in zip(runs["params"], runs["res"][factor]) if p.delta == delta]


# ================================================================ tests
@pytest.mark.parametrize("delta", DELTAS)
def test_onset_with_strength_disorder_equals_static_prediction(runs, delta):
    """Default rate, L = 12, seeds 0-2: the first break of each run happens at the strain
    the static linear solution predicts with the thresholds drawn here (the first beam
    whose exact criterion, on the field eps u1 with l = l0 (1 - eps), reaches 1), within
    1 %, and it is the same beam; the run used exactly those thresholds."""
    for p, res in zip(runs["params"], runs["res"][1.0]):
        if p.delta != delta:
            continue
        lat = build_lattice(p)
        np.testing.assert_array_equal(lat.seeds, res.data.lattice["seeds"])
        eps_th, theta_th = thresholds_from_seed(p, lat.n_beams)
        # the same draw (to rounding: the package writes mean (1 - d + 2 d u))
        np.testing.assert_allclose(res.data.beams["eps_th"], eps_th, rtol=1e-14, atol=0)
        np.testing.assert_allclose(res.data.beams["theta_th"], theta_th, rtol=1e-14, atol=0)
        layer = ref.RefLayer.from_lattice(lat, p, eps_th, theta_th)
        u1 = ref.static_solve(layer, ref.shrinkage_load(layer))      # response per unit strain
        eps_b = ref.first_break_of_linear_field(layer, u1)
        first = int(np.argmin(eps_b))
        eps_pred = float(eps_b[first])
        if delta > 0:   # disorder matters: the weakest beams break far below the mean threshold
            assert eps_pred < 0.6 * p.eps_th, eps_pred
        got = res.onset_strain
        assert math.isfinite(got), f"seed {p.seed}: no break up to {UNTIL}"
        beam = int(np.nanargmin(res.broken_at))
        # 1 %: the corotational field departs from the linear one by O(eps) ~ 1e-2 relative
        # in the kinematics, far less in the criterion (measured 0.05-0.5 %)
        assert abs(got / eps_pred - 1) <= 0.01, (p.seed, got, eps_pred, beam, first)
        assert beam == first, (p.seed, beam, first, got, eps_pred)


def test_onset_unchanged_when_the_rate_is_halved(runs):
    """eps_k at s and s/2 within 1e-5 in every sample (both delta); at 20 s it moves by
    more than that (the check can fail)."""
    on = {f: np.array([r.onset_strain for r in runs["res"][f]]) for f in FACTORS}
    assert np.all(np.isfinite(on[1.0])) and np.all(np.isfinite(on[0.5]))
    d_half = np.abs(on[0.5] - on[1.0])
    assert d_half.max() <= ONSET_TOL, d_half
    d_fast = np.abs(on[20.0] - on[1.0])
    assert d_fast.max() > ONSET_TOL, d_fast          # measured 9.4e-5 or more (five batches)


@pytest.mark.parametrize("delta", DELTAS)
def test_broken_fraction_unchanged_when_the_rate_is_halved(runs, delta):
    """Mean n_b(eps) over seeds 0-2 on 31 strains up to 0.03: s and s/2 within 0.01 up to a
    strain shift of W = 4e-4 (delta = 0 and 0.6) and pointwise (delta = 0.6); at delta = 0,
    20 s leaves the same band by far (the check can fail)."""
    slow, half = _by_delta(runs, delta, 1.0), _by_delta(runs, delta, 0.5)
    assert mean_nb(slow, [UNTIL])[0] > 0.3                 # the runs did break a good fraction
    ex = band_excess(slow, half, W)
    assert ex <= NB_TOL, ex                               # measured <= 0.008 (delta 0), 0.001 (0.6)
    if delta > 0:
        pointwise = float(np.abs(mean_nb(slow, GRID) - mean_nb(half, GRID)).max())
        assert pointwise <= NB_TOL, pointwise              # measured 0.0009-0.0035
    else:
        fast = _by_delta(runs, delta, 20.0)
        ex_fast = band_excess(slow, fast, W)
        assert ex_fast > NB_TOL, ex_fast                   # measured 0.08-0.12
