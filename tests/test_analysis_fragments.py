"""Fragments on hand-built lattices with a known set of broken beams: exact answers."""

from __future__ import annotations

import numpy as np
import pytest

from taichi_shrink.analysis import (BeamNetwork, FragmentHistory, Fragments, NotComputedError,
                                    moments_without_largest)
from taichi_shrink.analysis.synthetic import make_run, square_lattice_run
from taichi_shrink.runfile import read_run, write_run

# The 5 x 5 square lattice: polygon k = 5 iy + ix; the 16 perimeter polygons are the wall,
# the 9 free ones form the 3 x 3 block
#
#     16 17 18
#     11 12 13
#      6  7  8
#
# Breaking sequence (strain: beams):
BROKEN = {
    (1, 6): 0.005,                                   # a wall beam: no effect on fragments
    (6, 11): 0.010, (7, 12): 0.010, (8, 13): 0.010,  # row 1 splits off
    (12, 13): 0.020, (17, 18): 0.020,                # column 3 of rows 2-3 splits off
    (7, 8): 0.030,                                   # {6,7} and {8}
    (11, 12): 0.040, (16, 17): 0.040, (17, 22): 0.040,  # {11,16} and {12,17}: a 4-way tie
}
FREE = [6, 7, 8, 11, 12, 13, 16, 17, 18]

# expected per strain: fragments (as sets of polygons, in label order), masses in m0
EXPECTED = {
    0.0: [{6, 7, 8, 11, 12, 13, 16, 17, 18}],
    0.005: [{6, 7, 8, 11, 12, 13, 16, 17, 18}],
    0.01: [{6, 7, 8}, {11, 12, 13, 16, 17, 18}],
    0.02: [{6, 7, 8}, {11, 12, 16, 17}, {13, 18}],
    0.03: [{6, 7}, {8}, {11, 12, 16, 17}, {13, 18}],
    0.045: [{6, 7}, {8}, {11, 16}, {12, 17}, {13, 18}],
}


@pytest.fixture(scope="module")
def run():
    return square_lattice_run(5, BROKEN, final_strain=0.05)


def _groups(labels):
    k = labels.max() + 1
    return [set(np.flatnonzero(labels == q).tolist()) for q in range(k)]


def test_lattice_is_what_the_test_assumes(run):
    net = BeamNetwork.from_run(run)
    assert net.n_polygons == 25 and net.n_beams == 40          # 4-neighbour grid, 2 * 5 * 4
    assert sorted(np.flatnonzero(~net.polygon_boundary).tolist()) == FREE
    np.testing.assert_allclose(net.polygon_mass, 5.0, rtol=1e-12)
    assert net.m0 == pytest.approx(5.0, rel=1e-12)


@pytest.mark.parametrize("strain", sorted(EXPECTED))
def test_exact_labels_and_counts(run, strain):
    f = Fragments().compute(run, strain)
    want = EXPECTED[strain]
    assert f.n_fragments == len(want)
    assert _groups(f.labels) == want                           # labels in order of lowest polygon
    assert np.all(f.labels[net_boundary(run)] == -1)
    np.testing.assert_array_equal(f.sizes, [len(g) for g in want])
    np.testing.assert_allclose(f.masses, [len(g) for g in want], rtol=1e-12)
    np.testing.assert_allclose(f.masses_g, [5.0 * len(g) for g in want], rtol=1e-12)


def net_boundary(run):
    return np.asarray(run.lattice["boundary"], dtype=bool)


@pytest.mark.parametrize("strain,K,largest,M1,M2", [
    (0.0, 1, 9, 0, 0),
    (0.01, 2, 6, 3, 9),
    (0.02, 3, 4, 5, 9 + 4),
    (0.03, 4, 4, 5, 4 + 1 + 4),
    # tie: four fragments of mass 2 and one of 1; exactly one of the 2s is left out
    (0.045, 5, 2, 7, 1 + 3 * 4),
])
def test_moments_leave_exactly_one_largest_out(run, strain, K, largest, M1, M2):
    f = Fragments().compute(run, strain)
    assert f.n_fragments == K
    assert f.largest == pytest.approx(largest, rel=1e-12)
    assert f.M1 == pytest.approx(M1, rel=1e-12, abs=1e-12)
    assert f.M2 == pytest.approx(M2, rel=1e-12, abs=1e-12)
    assert f.M2_over_M1 == pytest.approx(M2 / M1 if M1 else 0.0, rel=1e-12)


def test_tie_for_largest_leaves_out_the_lowest_label(run):
    f = Fragments().compute(run, 0.045)
    np.testing.assert_allclose(f.masses, [2, 1, 2, 2, 2])
    assert f.largest_label == 0
    assert moments_without_largest(np.array([3.0, 1.0, 3.0])) == (3.0, 4.0, 10.0, 0)


def test_broken_fraction_counts_wall_beams(run):
    f = Fragments().compute(run, 0.005)
    assert f.n_broken == 1 and f.broken_fraction == pytest.approx(1 / 40)
    f = Fragments().compute(run, 0.05)
    assert f.n_broken == len(BROKEN) and f.broken_fraction == pytest.approx(len(BROKEN) / 40)


def test_include_boundary_switch(run):
    # wall included: all 25 polygons; {12, 17} is cut off the ring at 0.04 (17-22 broken)
    f = Fragments(include_boundary=True).compute(run, 0.045)
    assert f.n_fragments == 2
    assert _groups(f.labels)[1] == {12, 17}
    assert f.largest == pytest.approx(23.0) and f.M1 == pytest.approx(2.0) and f.M2 == pytest.approx(4.0)
    assert Fragments(include_boundary=True).compute(run, 0.0).largest == pytest.approx(25.0)


def test_hand_chosen_masses_through_a_file(tmp_path):
    mass = 1.0 + np.arange(25.0)                               # m0 = 13 g
    r = square_lattice_run(5, BROKEN, mass=mass)
    path = write_run(tmp_path / "masses.h5", r)
    f = Fragments().compute(path, 0.045)
    groups = EXPECTED[0.045]
    want_g = np.array([sum(mass[k] for k in g) for g in groups])
    np.testing.assert_allclose(f.masses_g, want_g, rtol=1e-12)
    np.testing.assert_allclose(f.masses, want_g / 13.0, rtol=1e-12)
    assert f.m0 == pytest.approx(13.0)
    big = int(np.argmax(want_g))
    rest = np.delete(want_g, big) / 13.0
    assert f.largest == pytest.approx(want_g.max() / 13.0)
    assert f.M1 == pytest.approx(rest.sum()) and f.M2 == pytest.approx((rest ** 2).sum())
    h = FragmentHistory().compute(read_run(path))
    st = h.at([0.045])
    assert st.M1[0] == pytest.approx(f.M1, rel=1e-13) and st.M2[0] == pytest.approx(f.M2, rel=1e-13)


def test_layer_without_free_polygons():
    # every polygon is wall: no fragment at all
    r = make_run(np.full(4, 5.0), np.ones(4, bool), [0, 0, 1, 2], [1, 2, 3, 3], [0.01, np.nan, np.nan, 0.02])
    f = Fragments().compute(r, 0.03)
    assert f.n_fragments == 0 and len(f.masses) == 0 and f.largest_label == -1
    assert f.largest == 0.0 and f.M1 == 0.0 and f.M2 == 0.0 and f.M2_over_M1 == 0.0
    assert np.all(f.labels == -1)
    st = FragmentHistory().compute(r).at([0.0, 0.015, 0.03])
    np.testing.assert_array_equal(st.fragments, [0, 0, 0])
    np.testing.assert_array_equal(st.largest, [0, 0, 0])
    np.testing.assert_array_equal(st.M2_over_M1, [0, 0, 0])
    np.testing.assert_allclose(st.broken_fraction, [0, 0.25, 0.5])
    # with the wall included it has fragments: at 0.03 beams 0-1 and 2-3 are broken,
    # 0-2 and 1-3 intact -> {0, 2} and {1, 3}
    g = Fragments(include_boundary=True).compute(r, 0.03)
    assert g.n_fragments == 2 and _groups(g.labels) == [{0, 2}, {1, 3}]
    assert g.M2_over_M1 == pytest.approx(2.0)


def test_isolated_polygons_are_fragments_of_one():
    # 3 free polygons, no beams among them at all
    r = make_run([1.0, 2.0, 4.0], [False, False, False], [], [], [], final_strain=0.05)
    f = Fragments().compute(r, 0.0)
    assert f.n_fragments == 3
    m0 = 7.0 / 3.0
    np.testing.assert_allclose(f.masses, np.array([1, 2, 4]) / m0)
    assert f.M1 == pytest.approx(3 / m0) and f.M2 == pytest.approx(5 / m0 ** 2)


def test_results_refuse_to_be_read_before_compute():
    f = Fragments()
    for name in ("labels", "masses", "masses_g", "n_fragments", "largest", "M1", "M2",
                 "M2_over_M1", "strain", "broken_fraction"):
        with pytest.raises(NotComputedError, match="before Fragments.compute"):
            getattr(f, name)
    with pytest.raises(NotComputedError):
        FragmentHistory().at([0.0])
    with pytest.raises(NotComputedError):
        FragmentHistory().critical_strain


def test_broken_exactly_at_the_strain_counts_as_broken(run):
    assert Fragments().compute(run, 0.01).n_fragments == 2
    assert Fragments().compute(run, np.nextafter(0.01, 0)).n_fragments == 1


def test_one_strain_at_a_time(run):
    from taichi_shrink.errors import ParameterError
    with pytest.raises(ParameterError, match="one number"):
        Fragments().compute(run, [0.01, 0.02])
