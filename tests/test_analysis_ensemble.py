"""Ensemble statistics over run files: grouping, means and standard errors against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_shrink.analysis import Ensemble, Fragments, NotComputedError, mean_sem
from taichi_shrink.analysis.synthetic import synthetic_run
from taichi_shrink.errors import ParameterError
from taichi_shrink.runfile import read_run, write_run

# (delta, a, seed, until): two deltas at a = 0.8, one delta at a = 0.5; one run of the
# delta = 0.6 group stops earlier (until is not grouped by)
RUNS = [(0.2, 0.8, 1, 0.05), (0.2, 0.8, 2, 0.05), (0.2, 0.8, 3, 0.05),
        (0.6, 0.8, 4, 0.05), (0.6, 0.8, 5, 0.045), (0.6, 0.8, 6, 0.05), (0.6, 0.8, 7, 0.05),
        (0.2, 0.5, 8, 0.05), (0.2, 0.5, 9, 0.05)]
GRID = 26


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ens")
    out = []
    for delta, a, seed, until in RUNS:
        out.append(str(write_run(d / f"run_d{delta}_a{a}_s{seed}.h5",
                                 synthetic_run(L=10, seed=seed, delta=delta, a=a, until=until))))
    return out


@pytest.fixture(scope="module")
def ens(files):
    return Ensemble(grid=GRID).compute(files)


def _direct(paths, strains):
    """Per run, per strain, by the independent Fragments object."""
    ratio = np.array([[Fragments().compute(p, s).M2_over_M1 for s in strains] for p in paths])
    nb = np.array([[Fragments().compute(p, s).broken_fraction for s in strains] for p in paths])
    return ratio, nb


def test_grouping_by_delta_and_the_other_differing_parameter(ens, files):
    assert ens.group_keys == ["delta", "a"]
    assert [(g.params["delta"], g.params["a"], g.n_runs) for g in ens.groups] == [
        (0.2, 0.5, 2), (0.2, 0.8, 3), (0.6, 0.8, 4)]
    g = ens.group(delta=0.6)
    assert sorted(g.seeds.tolist()) == [4, 5, 6, 7]
    np.testing.assert_allclose(g.strains, np.linspace(0, 0.045, GRID))   # smallest final strain


@pytest.mark.parametrize("delta,a", [(0.2, 0.8), (0.6, 0.8), (0.2, 0.5)])
def test_means_and_standard_errors_equal_numpy(ens, files, delta, a):
    members = [f for f, (d, aa, _, _) in zip(files, RUNS) if d == delta and aa == a]
    g = ens.group(delta=delta, a=a)
    assert g.files == members
    ratio, nb = _direct(members, g.strains)
    n = len(members)
    np.testing.assert_allclose(g.M_av, ratio.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g.M_av_sem, ratio.std(axis=0, ddof=1) / np.sqrt(n), rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(g.n_b, nb.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g.n_b_sem, nb.std(axis=0, ddof=1) / np.sqrt(n), rtol=1e-10, atol=1e-15)
    # onset strains: the first break of each file
    eps_k = []
    for p in members:
        eps_k.append(np.nanmin(read_run(p).beams["broken_at"]))
    eps_k = np.array(eps_k)
    np.testing.assert_array_equal(g.eps_k, eps_k)
    assert g.eps_k_mean == pytest.approx(eps_k.mean(), rel=1e-13)
    assert g.eps_k_std == pytest.approx(eps_k.std(ddof=1), rel=1e-10)
    assert g.eps_k_sem == pytest.approx(eps_k.std(ddof=1) / np.sqrt(n), rel=1e-10)
    assert g.eps_c_std == pytest.approx(np.nanstd(g.eps_c, ddof=1), rel=1e-10)
    # max M_av on the grid
    mean = ratio.mean(axis=0)
    k = int(np.argmax(mean))
    assert g.M_av_max == pytest.approx(mean[k], rel=1e-12)
    assert g.M_av_max_strain == g.strains[k]
    assert g.M_av_max_sem == pytest.approx(ratio[:, k].std(ddof=1) / np.sqrt(n), rel=1e-10)
    assert g.M_av_max > 0


def test_summary_columns(ens):
    s = ens.summary()
    np.testing.assert_array_equal(s["delta"], [0.2, 0.2, 0.6])
    np.testing.assert_array_equal(s["a"], [0.5, 0.8, 0.8])
    np.testing.assert_array_equal(s["n_runs"], [2, 3, 4])
    for k in ("eps_k_mean", "eps_k_std", "eps_c_mean", "eps_c_std", "M_av_max", "M_av_max_sem"):
        assert np.all(np.isfinite(s[k])), k
    # strength disorder lowers the onset: eps_k ~ eps_th (1 - delta) / (1 + spread)
    assert s["eps_k_mean"][2] < s["eps_k_mean"][1]


def test_explicit_strains_and_single_run_sem_is_nan(files):
    e = Ensemble(strains=[0.0, 0.03, 0.04]).compute(files[:1])
    g = e.groups[0]
    assert g.n_runs == 1 and np.all(np.isnan(g.M_av_sem)) and np.isnan(g.eps_k_std)
    with pytest.raises(ParameterError, match="outside the range of run file"):
        Ensemble(strains=[0.048]).compute(files)          # one run ends at 0.045


def test_mean_sem_ignores_nan():
    x = np.array([1.0, np.nan, 3.0, 5.0])
    m, s, e = mean_sem(x)
    assert m == 3.0 and s == pytest.approx(2.0) and e == pytest.approx(2.0 / np.sqrt(3))


def test_not_computed_and_empty():
    with pytest.raises(NotComputedError):
        Ensemble().groups
    with pytest.raises(ParameterError, match="at least one run"):
        Ensemble().compute([])


def test_gamma_fit_over_groups(ens, files):
    with pytest.raises(ParameterError, match="one group per delta"):
        ens.gamma_fit()                                   # two groups at delta = 0.2
    from taichi_shrink.analysis import fit_gamma
    sub = Ensemble(grid=GRID).compute(files[:7])          # a = 0.8 only: delta 0.2 and 0.6
    s = sub.summary()
    g = sub.gamma_fit()
    ref = fit_gamma(s["delta"], s["M_av_max"], s["M_av_max_sem"])
    assert g.gamma == pytest.approx(ref.gamma, rel=1e-12) and g.gamma_err == pytest.approx(ref.gamma_err)
    assert g.absolute_errors and g.n_points == 2
