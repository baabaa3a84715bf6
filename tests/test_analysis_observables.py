"""Per-run observables: n_b, K, largest, M1, M2, M2/M1 on a grid or at chosen strains; ε_k, ε_c."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_shrink.analysis import Fragments, NotComputedError, RunObservables
from taichi_shrink.analysis.synthetic import square_lattice_run, synthetic_run
from taichi_shrink.errors import ParameterError

BROKEN = {(1, 6): 0.005, (6, 11): 0.010, (7, 12): 0.010, (8, 13): 0.010, (12, 13): 0.020,
          (17, 18): 0.020, (7, 8): 0.030, (11, 12): 0.040, (16, 17): 0.040, (17, 22): 0.040}


def test_chosen_strains_hand_built():
    r = square_lattice_run(5, BROKEN, delta=0.3, seed=17)
    o = RunObservables(strains=[0.0, 0.01, 0.02, 0.03, 0.045]).compute(r)
    np.testing.assert_array_equal(o.fragments, [1, 2, 3, 4, 5])
    np.testing.assert_allclose(o.largest, [9, 6, 4, 4, 2])
    np.testing.assert_allclose(o.M1, [0, 3, 5, 5, 7])
    np.testing.assert_allclose(o.M2, [0, 9, 13, 9, 13])
    np.testing.assert_allclose(o.M2_over_M1, [0, 3, 13 / 5, 9 / 5, 13 / 7])
    np.testing.assert_allclose(o.broken_fraction, np.array([0, 4, 6, 7, 10]) / 40)
    assert o.onset_strain == pytest.approx(0.005) and o.critical_strain == pytest.approx(0.01)
    assert o.delta == 0.3 and o.seed == 17
    rows = o.rows()
    assert len(rows) == 5 and rows[2]["fragments"] == 3 and rows[2]["delta"] == 0.3
    assert rows[4]["eps_c"] == pytest.approx(0.01) and rows[0]["eps_k"] == pytest.approx(0.005)


def test_grid_runs_from_zero_to_final_strain_and_matches_fragments():
    r = synthetic_run(L=16, seed=5, delta=0.4, until=0.045)
    o = RunObservables(grid=31).compute(r)
    np.testing.assert_allclose(o.strain, np.linspace(0, 0.045, 31))
    for k in (0, 10, 20, 25, 30):
        f = Fragments().compute(r, o.strain[k])
        assert o.fragments[k] == f.n_fragments
        assert o.M2_over_M1[k] == pytest.approx(f.M2_over_M1, rel=1e-11, abs=1e-14)
    # n_b is non-decreasing, K eventually grows
    assert np.all(np.diff(o.broken_fraction) >= 0) and o.fragments[-1] > 1
    # onset: the first break, exactly
    b = r.beams["broken_at"]
    assert o.onset_strain == np.nanmin(b)
    # critical strain: brute force over every distinct breaking strain
    ev = np.unique(b[np.isfinite(b)])
    ratios = [Fragments().compute(r, s).M2_over_M1 for s in ev]
    assert o.critical_strain == ev[int(np.argmax(ratios))]
    assert o.max_M2_over_M1 == pytest.approx(max(ratios), rel=1e-12)


def test_default_grid_and_bad_arguments():
    r = square_lattice_run(5, BROKEN)
    assert len(RunObservables().compute(r).strain) == 101
    with pytest.raises(ParameterError, match="not both"):
        RunObservables(strains=[0.01], grid=5)
    with pytest.raises(ParameterError, match="'grid'"):
        RunObservables(grid=1)
    with pytest.raises(NotComputedError):
        RunObservables().M2_over_M1
