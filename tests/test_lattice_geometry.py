"""The lattice of ``build_lattice`` checked independently (MODEL.md §1 and §2).

§1: one seed per unit plaquette, uniform in the centred square of side a (polygon
k = iy * L + ix sits in plaquette (ix, iy), as taichi_shrink.lattice.random_seeds
documents); the clipped Voronoi cells, checked by nearest-seed queries (scipy cKDTree)
and a plain point-in-convex-polygon test, not by the package's mirror-trick algorithm;
convex counter-clockwise polygons; the boundary polygons (those that reach the perimeter),
from the lower envelope of the seed distances along each side.
§2: the beam network, from the vertices two polygons share (not from scipy's ridges);
coordination ~ 6 in the bulk; the ``edge_tol`` switch.

Pure numpy/scipy: no Taichi kernel runs here.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import scipy.stats
from scipy.spatial import cKDTree

from taichi_shrink import Params
from taichi_shrink.lattice import build_lattice


@functools.lru_cache(maxsize=None)
def lattice(L, a, seed, edge_tol=1e-9):
    return build_lattice(Params(L=L, a=a, seed=seed, edge_tol=edge_tol))


def padded_polygons(lat):
    """(N, w, 2) rows of each polygon's vertices, padded by repeating its last vertex, and
    the (N, w, 2) successor of each (the padding adds zero-length edges only)."""
    count = np.diff(lat.polygon_vert_offset)
    w = int(count.max())
    col = np.minimum(np.arange(w)[None, :], count[:, None] - 1)
    here = lat.polygon_verts[lat.polygon_vert_offset[:-1, None] + col]
    return here, np.roll(here, -1, axis=1)


def containing_polygons(lat, pts):
    """(point, polygon) index pairs with the point inside the convex counter-clockwise
    polygon: bounding-box candidates, then every edge's signed distance > -1e-12."""
    here, succ = padded_polygons(lat)
    lo, hi = here.min(axis=1), here.max(axis=1)
    box = np.all((pts[:, None, :] >= lo[None] - 1e-9) & (pts[:, None, :] <= hi[None] + 1e-9), axis=2)
    ip, ik = np.nonzero(box)
    e = succ[ik] - here[ik]                                   # (C, w, 2)
    r = pts[ip, None, :] - here[ik]
    length = np.hypot(e[..., 0], e[..., 1])
    cross = e[..., 0] * r[..., 1] - e[..., 1] * r[..., 0]
    dist = np.where(length > 0, cross / np.where(length > 0, length, 1.0), np.inf)
    inside = np.all(dist > -1e-12, axis=1)
    return ip[inside], ik[inside]


def shared_edges(lat, tol=1e-9):
    """{(i, j): (2, 2) end points} of the polygon pairs i < j with two common vertices
    (to ``tol``), found by a KD-tree over all polygon vertices."""
    verts = lat.polygon_verts
    owner = np.repeat(np.arange(lat.n_polygons), np.diff(lat.polygon_vert_offset))
    pairs = cKDTree(verts).query_pairs(tol, output_type="ndarray")
    pairs = pairs[owner[pairs[:, 0]] != owner[pairs[:, 1]]]
    # the vertex on the side of the lower-numbered polygon of each pair
    u, w = pairs.T
    first = np.where(owner[u] < owner[w], u, w)
    second = np.where(owner[u] < owner[w], w, u)
    common: dict[tuple[int, int], set[int]] = {}
    for v1, v2 in zip(first, second):
        common.setdefault((int(owner[v1]), int(owner[v2])), set()).add(int(v1))
    edges = {}
    for key, vs in common.items():
        # convex cells with disjoint interiors meet in one segment: at most 2 vertices
        assert len(vs) <= 2, f"polygons {key} share {len(vs)} vertices"
        if len(vs) == 2:
            edges[key] = verts[sorted(vs)]
    return edges


def lower_envelope(slope, icpt, t0, t1, tol):
    """Indices of the lines slope * t + icpt that are the lowest somewhere on [t0, t1]
    (exact recursion: a line lowest at both ends of an interval is lowest on all of it)."""
    def lowest(t):
        return int(np.argmin(slope * t + icpt))

    def rec(ta, tb, ia, ib):
        if ia == ib:
            return {ia}
        ts = (icpt[ib] - icpt[ia]) / (slope[ia] - slope[ib])
        k = lowest(ts)
        if slope[k] * ts + icpt[k] < slope[ia] * ts + icpt[ia] - tol:
            return rec(ta, ts, ia, k) | rec(ts, tb, k, ib)
        return {ia, ib}
    return rec(t0, t1, lowest(t0), lowest(t1))


# ================================================================ §1 seeds
@pytest.mark.parametrize("a, seed", [(0.8, 5), (1.0, 6)])
def test_seeds_uniform_in_the_centred_square_of_their_plaquette(a, seed):
    """Seed k = iy*L + ix minus the plaquette centre (ix + 1/2, iy + 1/2) lies in
    [-a/2, a/2]^2 (exact) and is uniform there: KS per coordinate, chi^2 of the joint
    4 x 4 histogram, no x-y or neighbour correlation (L = 40, fixed seed)."""
    L = 40
    seeds = lattice(L, a, seed).seeds
    assert seeds.shape == (L * L, 2)
    iy, ix = np.divmod(np.arange(L * L), L)
    centre = np.stack([ix + 0.5, iy + 0.5], axis=1)
    # exact: the true point lies in [c - a/2, c + a/2] and rounding is monotone, so the
    # stored seed lies between the rounded corners, with no tolerance at all
    assert np.all(seeds >= centre - a / 2) and np.all(seeds <= centre + a / 2)
    if a < 1.0:      # strictly inside its own plaquette: the numbering k = iy * L + ix
        np.testing.assert_array_equal(np.floor(seeds), np.stack([ix, iy], axis=1))
    off = seeds - centre
    for c in (0, 1):
        # uniform on [-a/2, a/2]: at n = 1600, p < 1e-3 needs a CDF distance above
        # 1.95/sqrt(n) ~ 0.05 (a side 0.85 a, a centre shifted by a/20); the extremes
        # below and the exact bound above pin the side to [0.98 a, a]
        assert scipy.stats.kstest(off[:, c], "uniform", args=(-a / 2, a)).pvalue > 1e-3
        # the extremes reach the ends of the interval: P(a gap > a/100) = 0.99^1600 ~ 1e-7
        assert off[:, c].min() < -a / 2 + a / 100 and off[:, c].max() > a / 2 - a / 100
    # joint uniformity (independence of x and y): 16 cells of 100 expected points each
    cell = np.minimum((off / a + 0.5) * 4, 3.999).astype(int)
    counts = np.bincount(cell[:, 0] * 4 + cell[:, 1], minlength=16)
    assert scipy.stats.chisquare(counts).pvalue > 1e-3
    # independent per plaquette: correlation coefficients ~ N(0, 1/sqrt(n)); 5 sigma
    bound = 5.0 / math.sqrt(L * L)
    grid = off.reshape(L, L, 2)
    for x, y in [(off[:, 0], off[:, 1]),
                 (grid[:, :-1, 0].ravel(), grid[:, 1:, 0].ravel()),    # x offsets, neighbours in x
                 (grid[:-1, :, 1].ravel(), grid[1:, :, 1].ravel())]:   # y offsets, neighbours in y
        assert abs(np.corrcoef(x, y)[0, 1]) < bound


# ================================================================ §1 Voronoi cells
@pytest.mark.parametrize("L, a, seed", [(30, 0.8, 1), (24, 1.0, 7)])
def test_the_polygon_containing_a_point_is_the_cell_of_its_nearest_seed(L, a, seed):
    """10^4 random points of [0, L]^2 and the N seeds themselves: each lies in exactly one
    polygon (point-in-convex-polygon, 1e-12 margin), the polygon of its nearest seed
    (scipy cKDTree)."""
    lat = lattice(L, a, seed)
    pts = np.random.default_rng(11).random((10_000, 2)) * L
    pts = np.concatenate([pts, lat.seeds])
    _, nearest = cKDTree(lat.seeds).query(pts)
    ip, ik = containing_polygons(lat, pts)
    # a random point within 1e-12 of an edge (counted twice) or at a distance tie (within
    # ~1e-12) has probability ~ 1e-8 here: each point must be in exactly one polygon
    assert np.array_equal(np.bincount(ip, minlength=len(pts)), np.ones(len(pts), dtype=int))
    owner = np.empty(len(pts), dtype=int)
    owner[ip] = ik
    np.testing.assert_array_equal(owner, nearest)
    np.testing.assert_array_equal(owner[-lat.n_polygons:], np.arange(lat.n_polygons))


@pytest.mark.parametrize("L, a, seed", [(30, 0.8, 1), (24, 1.0, 7)])
def test_polygons_are_convex_and_counter_clockwise_inside_the_square(L, a, seed):
    """Every polygon turns left at every vertex (edge cross products > 0) and its turning
    angles sum to 2 pi (1e-9: a simple convex polygon, not a star that winds twice);
    all vertices lie in [0, L]^2."""
    lat = lattice(L, a, seed)
    assert np.all(lat.polygon_verts >= 0.0) and np.all(lat.polygon_verts <= L)
    for k in range(lat.n_polygons):
        v = lat.polygon(k)
        assert len(v) >= 3
        e = np.roll(v, -1, axis=0) - v
        en = np.roll(e, -1, axis=0)
        cross = e[:, 0] * en[:, 1] - e[:, 1] * en[:, 0]
        dot = (e * en).sum(axis=1)
        assert np.all(cross > 0.0), f"polygon {k} is not convex counter-clockwise"
        assert abs(np.arctan2(cross, dot).sum() - 2 * math.pi) <= 1e-9


@pytest.mark.parametrize("L, a, seed", [(30, 0.8, 1), (24, 1.0, 7)])
def test_boundary_polygons_are_the_cells_that_reach_the_perimeter(L, a, seed):
    """polygon_boundary = the seeds nearest to some point of the perimeter: the exact lower
    envelope of the squared distances along each side (lines in the side coordinate)."""
    lat = lattice(L, a, seed)
    x, y = lat.seeds.T
    # |p - s|^2 - t^2 along each side p(t), t in [0, L]: slope * t + intercept
    sides = [(-2 * y, x**2 + y**2),               # x = 0, p = (0, t)
             (-2 * y, (L - x)**2 + y**2),         # x = L
             (-2 * x, x**2 + y**2),               # y = 0, p = (t, 0)
             (-2 * x, x**2 + (L - y)**2)]         # y = L
    reach = set()
    for slope, icpt in sides:
        reach |= lower_envelope(slope, icpt, 0.0, float(L), tol=1e-9)
    expected = np.zeros(lat.n_polygons, dtype=bool)
    expected[sorted(reach)] = True
    np.testing.assert_array_equal(lat.polygon_boundary, expected)
    # not the outer ring of plaquettes: with disorder some ring cells lose the perimeter
    # (and at a = 1 some second-row cells reach it), so an index rule would fail here
    iy, ix = np.divmod(np.arange(L * L), L)
    ring = (ix == 0) | (iy == 0) | (ix == L - 1) | (iy == L - 1)
    assert np.any(expected != ring)


# ================================================================ §2 beams
def test_beams_are_the_polygon_pairs_sharing_an_edge():
    """{(i, j)} of the beams = {polygon pairs with two common vertices (1e-9) more than
    edge_tol = 1e-9 apart}, both directions; each beam's shared edge is those two vertices
    (1e-9), and beams are sorted, i < j, without repeats (L = 30, a = 0.8)."""
    lat = lattice(30, 0.8, 2)
    edges = shared_edges(lat)
    expected = {key for key, e in edges.items() if np.hypot(*(e[1] - e[0])) > 1e-9}
    beams = list(zip(lat.beam_i.tolist(), lat.beam_j.tolist()))
    assert np.all(lat.beam_i < lat.beam_j)
    assert beams == sorted(set(beams))
    assert set(beams) - expected == set()       # every beam joins polygons with a common edge
    assert expected - set(beams) == set()       # every common edge carries a beam
    for b, key in enumerate(beams):
        got = lat.beam_edge[b][np.lexsort(lat.beam_edge[b].T[::-1])]
        want = edges[key][np.lexsort(edges[key].T[::-1])]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_mean_coordination_of_interior_polygons_is_six():
    """Mean number of beams of the non-boundary polygons = 6 +- 0.05 (L = 30, a = 0.8)."""
    # Euler's formula for the patch of F interior cells of a trivalent tiling gives
    # sum(6 - n_k) = 6 + b3 - b2 (b2, b3: patch-boundary vertices whose third edge points
    # out, in), a perimeter term: mean = 6 - O(1/L). Observed 5.995 +- 0.003 over seeds
    # 0-29 (min 5.985); 0.05 ~ 1.5/L leaves room, and a square (4) or triangular-with-
    # diagonals network is far outside.
    lat = lattice(30, 0.8, 3)
    z = np.bincount(np.concatenate([lat.beam_i, lat.beam_j]), minlength=lat.n_polygons)
    interior = ~lat.polygon_boundary
    assert interior.sum() >= 700
    assert abs(z[interior].mean() - 6.0) <= 0.05


def test_a_larger_edge_tol_drops_exactly_the_beams_of_short_edges():
    """edge_tol = 0.05 vs the default 1e-9 on the same seeds: the beams lost are exactly
    those with S0 <= 0.05 at the default, none is gained, and the kept beams keep their
    shared edge (exact: the same Voronoi vertices). The polygons are the default's, vertex
    for vertex, so they still tile the square: edge_tol takes beams away, not edges."""
    tol = 0.05
    lat0, lat1 = lattice(30, 0.8, 4), lattice(30, 0.8, 4, edge_tol=tol)
    np.testing.assert_array_equal(lat1.seeds, lat0.seeds)
    b0 = list(zip(lat0.beam_i.tolist(), lat0.beam_j.tolist()))
    b1 = list(zip(lat1.beam_i.tolist(), lat1.beam_j.tolist()))
    short = {key for key, s in zip(b0, lat0.beam_S0) if s <= tol}
    assert len(short) >= 20           # a real test: at a = 0.8 some 70 edges are that short
    assert set(b1) - set(b0) == set()
    assert set(b0) - set(b1) == short
    keep = np.array([key not in short for key in b0])
    np.testing.assert_array_equal(lat1.beam_edge, lat0.beam_edge[keep])
    np.testing.assert_array_equal(lat1.polygon_vert_offset, lat0.polygon_vert_offset)
    np.testing.assert_array_equal(lat1.polygon_verts, lat0.polygon_verts)
    np.testing.assert_array_equal(lat1.polygon_area, lat0.polygon_area)
    assert abs(lat1.polygon_area.sum() - 30 ** 2) < 1e-9
