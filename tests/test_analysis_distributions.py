"""Fragment mass densities on logarithmic bins, pooled over samples, and their rescaling."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_shrink.analysis import MassDistribution, NotComputedError, log_bins, pooled_fragment_masses
from taichi_shrink.analysis.synthetic import square_lattice_run, synthetic_run
from taichi_shrink.errors import ParameterError

BROKEN = {(1, 6): 0.005, (6, 11): 0.010, (7, 12): 0.010, (8, 13): 0.010, (12, 13): 0.020,
          (17, 18): 0.020, (7, 8): 0.030, (11, 12): 0.040, (16, 17): 0.040, (17, 22): 0.040}


def test_pooled_density_exact_on_hand_built_runs():
    # two identical samples, fragments at 0.045 of masses [2, 1, 2, 2, 2] each
    runs = [square_lattice_run(5, BROKEN), square_lattice_run(5, BROKEN)]
    d = MassDistribution(edges=[0.5, 1.5, 3.0]).compute(runs, 0.045)
    assert d.n_samples == 2 and d.n_fragments == 10
    np.testing.assert_array_equal(d.counts, [2, 8])
    np.testing.assert_allclose(d.density, [2 / (10 * 1.0), 8 / (10 * 1.5)])
    np.testing.assert_allclose(d.density_err, [np.sqrt(2) / 10, np.sqrt(8) / 15])
    np.testing.assert_allclose(d.centers, [np.sqrt(0.75), np.sqrt(4.5)])
    assert d.mean_mass == pytest.approx(1.8)
    np.testing.assert_allclose(d.x, d.centers / 1.8)
    np.testing.assert_allclose(d.psi, d.density * 1.8)
    # the largest of each sample left out: 4 fragments each
    e = MassDistribution(edges=[0.5, 1.5, 3.0], exclude_largest=True).compute(runs, 0.045)
    np.testing.assert_array_equal(e.counts, [2, 6])


def test_log_bins():
    e = log_bins(1.0, 1000.0, 5)
    assert len(e) == 16
    np.testing.assert_allclose(np.diff(np.log10(e)), 0.2, rtol=1e-6)
    assert e[0] < 1.0 and e[-1] > 1000.0
    assert len(log_bins(2.0, 2.0)) == 2
    with pytest.raises(ParameterError):
        log_bins(0.0, 10.0)


def test_density_normalised_and_all_fragments_binned():
    runs = [synthetic_run(L=20, seed=s, delta=0.8) for s in range(3)]
    masses, n = pooled_fragment_masses(runs, 0.045)
    d = MassDistribution(per_decade=4).compute(runs, 0.045)
    assert n == 3 and d.n_fragments == len(masses) == d.counts.sum() > 100
    assert np.sum(d.density * np.diff(d.edges)) == pytest.approx(1.0, rel=1e-12)
    assert np.sum(d.psi * np.diff(d.x_edges)) == pytest.approx(1.0, rel=1e-12)
    assert d.mean_mass == pytest.approx(masses.mean())
    # boundary excluded: pooled mass = all free polygons
    free = sum(r.lattice["mass"][~r.lattice["boundary"]].sum() / r.lattice["mass"].mean() for r in runs)
    assert masses.sum() == pytest.approx(free, rel=1e-12)


def test_rescaling_collapses_scaled_samples():
    # a sample and the same sample 3 times heavier collapse exactly onto one Psi(x)
    m = np.random.default_rng(1).lognormal(1.0, 0.5, 5000)
    e = log_bins(m.min(), m.max(), 6)
    a = MassDistribution(edges=e).compute_from_masses(m)
    b = MassDistribution(edges=3 * e).compute_from_masses(3 * m)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12)
    np.testing.assert_allclose(a.psi, b.psi, rtol=1e-12)
    np.testing.assert_allclose(b.density, a.density / 3, rtol=1e-12)


def test_not_computed():
    with pytest.raises(NotComputedError):
        MassDistribution().density
