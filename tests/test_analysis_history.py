"""The one-pass history against a fresh connected-components count at every breaking event."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from taichi_shrink.analysis import BeamNetwork, FragmentHistory, Fragments, strain_grid
from taichi_shrink.analysis.synthetic import square_lattice_run, synthetic_run
from taichi_shrink.params import Params
from workers import THREADS


# the hand-built sequence of test_analysis_fragments.py on the 5 x 5 square lattice
BROKEN = {(1, 6): 0.005, (6, 11): 0.010, (7, 12): 0.010, (8, 13): 0.010, (12, 13): 0.020,
          (17, 18): 0.020, (7, 8): 0.030, (11, 12): 0.040, (16, 17): 0.040, (17, 22): 0.040}


def fresh_stats(net: BeamNetwork, strain: float, include_boundary: bool = False):
    """Reference: scipy csgraph on the beams intact at ``strain`` (independent of the package)."""
    nodes = np.ones(net.n_polygons, bool) if include_boundary else ~net.polygon_boundary
    intact = ~(net.beam_broken_at <= strain)
    e = intact & nodes[net.beam_i] & nodes[net.beam_j]
    n = net.n_polygons
    g = coo_matrix((np.ones(e.sum()), (net.beam_i[e], net.beam_j[e])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    lab = lab[nodes]
    _, lab = np.unique(lab, return_inverse=True)
    m = np.bincount(lab, weights=net.polygon_mass[nodes]) / net.polygon_mass.mean()
    if len(m) == 0:
        return 0, 0.0, 0.0, 0.0
    m = np.sort(m)
    rest = m[:-1]
    return len(m), m[-1], rest.sum(), (rest ** 2).sum()


def assert_history_matches_fresh(net: BeamNetwork, include_boundary: bool = False) -> int:
    h = FragmentHistory(include_boundary).compute(net)
    ev = h.events()
    ev_strains = np.unique(net.beam_broken_at[np.isfinite(net.beam_broken_at)])
    np.testing.assert_array_equal(h.event_strains, ev_strains)
    assert len(ev) == len(ev_strains) > 0
    for k, s in enumerate(ev_strains):
        K, big, m1, m2 = fresh_stats(net, s, include_boundary)
        assert ev.fragments[k] == K, f"K at event {k} (strain {s})"
        assert ev.largest[k] == pytest.approx(big, rel=1e-12)
        assert ev.M1[k] == pytest.approx(m1, rel=1e-11, abs=1e-9)
        assert ev.M2[k] == pytest.approx(m2, rel=1e-11, abs=1e-9)
        assert ev.n_broken[k] == np.count_nonzero(net.beam_broken_at <= s)
    # the intact start and the end
    st = h.at([0.0, net.final_strain])
    for k, s in enumerate([0.0, net.final_strain]):
        K, big, m1, m2 = fresh_stats(net, s, include_boundary)
        assert st.fragments[k] == K and st.largest[k] == pytest.approx(big, rel=1e-12)
    return len(ev_strains)


@pytest.fixture(scope="module")
def random_run():
    """Random breaking order (with ties: several beams per strain step) on an L=30 random lattice."""
    return BeamNetwork.from_run(synthetic_run(L=30, seed=4, delta=0.6, load_spread=0.5))


def test_synthetic_run_has_ties_and_breaks_most_beams(random_run):
    b = random_run.beam_broken_at
    fin = b[np.isfinite(b)]
    assert 0.5 < len(fin) / len(b) < 1.0
    assert len(np.unique(fin)) < len(fin)                 # ties exist


def test_history_equals_fresh_count_at_every_event_synthetic(random_run):
    n_events = assert_history_matches_fresh(random_run)
    assert n_events > 300


def test_history_equals_fresh_count_with_boundary_included(random_run):
    assert_history_matches_fresh(random_run, include_boundary=True)


def test_history_at_any_strain_equals_fragments(random_run):
    h = FragmentHistory().compute(random_run)
    strains = np.random.default_rng(0).uniform(0, random_run.final_strain, 40)
    st = h.at(strains)
    for k, s in enumerate(strains):
        f = Fragments().compute(random_run, s)
        assert st.fragments[k] == f.n_fragments
        assert st.largest[k] == pytest.approx(f.largest, rel=1e-12)
        assert st.M1[k] == pytest.approx(f.M1, rel=1e-11, abs=1e-12)
        assert st.M2[k] == pytest.approx(f.M2, rel=1e-11, abs=1e-12)
        assert st.M2_over_M1[k] == pytest.approx(f.M2_over_M1, rel=1e-11, abs=1e-12)
        assert st.broken_fraction[k] == pytest.approx(f.broken_fraction, rel=1e-15)


def test_M1_M2_exactly_zero_while_one_fragment():
    # before any interior beam breaks there is one fragment: M1, M2 must be exactly 0
    run = synthetic_run(L=20, seed=1, delta=0.2)
    h = FragmentHistory().compute(run)
    st = h.at(strain_grid(h.final_strain, 200))
    one = st.fragments == 1
    assert one.any()
    assert np.all(st.M1[one] == 0.0) and np.all(st.M2[one] == 0.0) and np.all(st.M2_over_M1[one] == 0.0)


def test_onset_and_critical_strain_exact():
    h = FragmentHistory().compute(square_lattice_run(5, BROKEN))
    assert h.onset_strain == pytest.approx(0.005)
    # M2/M1 after each event: 0, 3, 13/5, 9/5, 13/7 -> maximum 3 at 0.01
    np.testing.assert_allclose(h.events().M2_over_M1, [0, 3, 13 / 5, 9 / 5, 13 / 7], rtol=1e-12)
    assert h.critical_strain == pytest.approx(0.01)
    assert h.max_M2_over_M1 == pytest.approx(3.0)


def test_no_break_gives_nan_onset_and_critical():
    h = FragmentHistory().compute(square_lattice_run(5, {}))
    assert np.isnan(h.onset_strain) and np.isnan(h.critical_strain)
    assert len(h.event_strains) == 0 and h.at([0.05]).fragments[0] == 1


def test_history_speed_L80_500_strains():
    """Issue: the statistics of one L = 80 run on 500 strains take well under a second."""
    net = BeamNetwork.from_run(synthetic_run(L=80, seed=2, delta=0.5))
    assert np.isfinite(net.beam_broken_at).sum() > 15000
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        st = FragmentHistory().compute(net).at(strain_grid(net.final_strain, 500))
        best = min(best, time.perf_counter() - t)
    assert len(st) == 500
    assert best < 0.25, f"history of an L=80 run on 500 strains took {best:.3f} s"


def _simulate_available() -> bool:
    try:
        import taichi_shrink.simulation as sim  # noqa: F401
    except ImportError:
        return False
    return hasattr(sim, "simulate")


@pytest.mark.skipif(not _simulate_available(), reason="taichi_shrink.simulate (the engine) is not there yet")
def test_history_equals_fresh_count_at_every_event_real_run(tmp_path):
    """A real run of the Taichi engine: L = 12, delta = 0.5, up to strain 0.05."""
    import taichi_shrink
    taichi_shrink.init(arch="cpu", threads=THREADS)
    out = tmp_path / "real.h5"
    taichi_shrink.simulate(Params(L=12, delta=0.5, until=0.05, seed=3), out=str(out))
    net = BeamNetwork.from_run(out)
    assert np.isfinite(net.beam_broken_at).sum() > 10, "the real run broke almost nothing"
    assert_history_matches_fresh(net)
    assert_history_matches_fresh(net, include_boundary=True)
