"""Mechanics of the engine (MODEL.md §2–5) against closed forms and an independent numpy
reference (tests/reference.py).

Tiers (STYLE.md): closed-form few-body cases (one beam, one oscillator, two squares in
contact); balance laws (rigid motions, moment balance); two implementations that must
agree (Taichi kernels vs numpy, dynamic relaxation vs a sparse direct solve, the dynamic
onset vs the static prediction).

Engines are compiled once per module (each new Engine instance costs ~1–2 s of Taichi
compilation) and reset between uses.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
import taichi as ti

import reference as ref
from taichi_shrink import Params
from taichi_shrink.engine import Engine, SampleSpec, assemble
from taichi_shrink.engine.physics import CHORD_LONG, CHORD_SHORT, SMALL_TURN, chord_angle, turn_cos_sin
from taichi_shrink.lattice import (build_lattice, draw_thresholds, polygon_geometry,
                                   random_seeds, seed_streams, voronoi_lattice)

HUGE = 1e9  # a breaking threshold that is never reached


# ================================================================ helpers
def make_engine(lattices, params, *, eps_th=None, theta_th=None, integrator="gear5",
                tension_only=True, contacts=True):
    """Engine for one or several (lattice, params) samples; thresholds default to HUGE."""
    if not isinstance(lattices, (list, tuple)):
        lattices, params = [lattices], [params]
    specs = []
    for lat, p in zip(lattices, params):
        B = lat.n_beams
        specs.append(SampleSpec(p, lat,
                                np.full(B, HUGE) if eps_th is None else eps_th,
                                np.full(B, HUGE) if theta_th is None else theta_th))
    model = assemble(specs)
    return Engine(model, params[0].dt, integrator, tension_only, contacts)


def square_lattice(L):
    """a = 0: the regular lattice of unit squares."""
    return voronoi_lattice(random_seeds(L, 0.0, seed_streams(0)[0]), L)


def beam_index(lat, i, j):
    i, j = min(i, j), max(i, j)
    k = np.nonzero((lat.beam_i == i) & (lat.beam_j == j))[0]
    assert len(k) == 1, f"no beam ({i}, {j})"
    return int(k[0])


def rel_err(a, b):
    """Max-norm error of a relative to the max-norm of b."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


def rot2(phi):
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


# ================================================================ fixtures
@pytest.fixture(scope="module")
def pair(ti_f64):
    """Two polygons joined by one oblique beam (both are boundary polygons: fixed for the
    integrator, but forces are computed for every polygon)."""
    lat = voronoi_lattice(np.array([[0.7, 0.6], [1.5, 1.3]]), 2)
    assert lat.n_polygons == 2 and lat.n_beams == 1
    p = Params()
    return {"lat": lat, "p": p, "layer": ref.RefLayer.from_lattice(lat, p), "engine": make_engine(lat, p)}


@pytest.fixture(scope="module")
def layer10(ti_f64):
    """An L = 10 random layer (a = 0.8) with disordered thresholds (delta = 0.3)."""
    p = Params(L=10, seed=4, delta=0.3)
    lat = build_lattice(p)
    et, tt = draw_thresholds(lat.n_beams, p)
    return {"lat": lat, "p": p, "layer": ref.RefLayer.from_lattice(lat, p, et, tt),
            "engine": make_engine(lat, p, eps_th=et, theta_th=tt)}


@pytest.fixture(scope="module")
def grid3(ti_f64):
    """3 x 3 unit squares (only the centre, polygon 4, is free); tension_only = False."""
    lat = square_lattice(3)
    p = Params(L=3)
    et, tt = draw_thresholds(lat.n_beams, p)
    return {"lat": lat, "p": p, "layer": ref.RefLayer.from_lattice(lat, p, et, tt),
            "engine": make_engine(lat, p, eps_th=et, theta_th=tt, tension_only=False, contacts=True)}


OSC_ZETA = (0.0, 0.05)


@pytest.fixture(scope="module")
def oscillators(ti_f64):
    """Per integrator: a batch of two 3 x 3 layers (zeta = 0 and 0.05), contacts off,
    default thresholds; the centre polygons (4 and 13) are the only free ones."""
    cache = {}

    def get(integrator):
        if integrator not in cache:
            lat = square_lattice(3)
            ps = [Params(L=3, zeta=z, integrator=integrator) for z in OSC_ZETA]
            et, tt = draw_thresholds(lat.n_beams, ps[0])
            specs = [SampleSpec(p, lat, et, tt) for p in ps]
            model = assemble(specs)
            cache[integrator] = (lat, ps, Engine(model, ps[0].dt, integrator, True, False))
        return cache[integrator]
    return get


# ================================================================ lattice
def test_lattice_areas_sum_to_sample_area():
    lat = build_lattice(Params(L=20, a=0.8, seed=2))
    assert lat.n_polygons == 400
    assert abs(lat.polygon_area.sum() - 400.0) <= 1e-9
    assert np.all(lat.polygon_area > 0)
    # first moment: the centroids weighted by area average to the sample centre
    np.testing.assert_allclose((lat.polygon_area[:, None] * lat.polygon_centroid).sum(0) / 400.0,
                               [10.0, 10.0], rtol=0, atol=1e-9)
    # each polygon's centroid, area and J agree with the independent shoelace
    for k in range(0, 400, 7):
        a, c, j = ref.shoelace(lat.polygon(k))
        assert abs(a - lat.polygon_area[k]) <= 1e-12
        assert np.abs(c - lat.polygon_centroid[k]).max() <= 1e-12
        assert abs(j - lat.polygon_inertia_area[k]) <= 1e-12


def cells_one_by_one(seeds, L, edge_tol=1e-9):
    """The cells of voronoi_lattice built polygon by polygon, as the first version of
    the package did: scipy's region of each seed, repeated vertices dropped, turned
    counter-clockwise, then polygon_geometry of each."""
    from scipy.spatial import Voronoi
    x, y = seeds.T
    mirrors = [np.stack([-x, y], 1), np.stack([2 * L - x, y], 1), np.stack([x, -y], 1), np.stack([x, 2 * L - y], 1)]
    vor = Voronoi(np.concatenate([seeds, *mirrors]))
    vv = vor.vertices.copy()
    for col in (0, 1):
        vv[np.abs(vv[:, col]) < 1e-9 * L, col] = 0.0
        vv[np.abs(vv[:, col] - L) < 1e-9 * L, col] = float(L)
    cells = []
    for k in range(len(seeds)):
        pv = vv[vor.regions[vor.point_region[k]]]
        keep = np.ones(len(pv), dtype=bool)
        for m in range(1, len(pv)):
            if np.hypot(*(pv[m] - pv[m - 1])) <= edge_tol:
                keep[m] = False
        pv = pv[keep]
        if len(pv) > 3 and np.hypot(*(pv[0] - pv[-1])) <= edge_tol:
            pv = pv[:-1]
        sx, sy = (pv - pv.mean(0)).T
        if (sx * np.roll(sy, -1) - np.roll(sx, -1) * sy).sum() < 0:
            pv = pv[::-1]
        cells.append((pv, *polygon_geometry(pv), bool(np.any((pv == 0.0) | (pv == float(L))))))
    return cells


@pytest.mark.parametrize("L, a, seed", [(30, 0.8, 1), (24, 1.0, 7), (12, 0.0, 0), (9, 0.3, 4)])
def test_lattice_cells_all_at_once_equal_the_cells_one_by_one(L, a, seed):
    """voronoi_lattice computes every cell's vertices, orientation and geometry at once;
    the numbers are those of the cell-by-cell construction, bit for bit (a = 0 has the
    repeated vertices of cocircular seeds, a = 1 cells of 8 vertices and more)."""
    seeds = random_seeds(L, a, seed_streams(seed)[0])
    lat = voronoi_lattice(seeds, L)
    cells = cells_one_by_one(seeds, L)
    counts = np.diff(lat.polygon_vert_offset)
    assert np.array_equal(counts, [len(c[0]) for c in cells])
    assert np.array_equal(lat.polygon_verts, np.concatenate([c[0] for c in cells]))
    assert np.array_equal(lat.polygon_area, [c[1] for c in cells])
    assert np.array_equal(lat.polygon_centroid, np.array([c[2] for c in cells]))
    assert np.array_equal(lat.polygon_inertia_area, [c[3] for c in cells])
    assert np.array_equal(lat.polygon_boundary, [c[4] for c in cells])
    if a == 0.0:
        assert np.all(counts == 4)                 # the repeated corner vertices are gone
    if a == 1.0:
        assert counts.max() >= 8


@pytest.mark.parametrize("L", [3, 7])
def test_square_lattice_at_a_zero(L):
    lat = square_lattice(L)
    assert lat.n_polygons == L * L
    assert lat.n_beams == 2 * L * (L - 1)
    np.testing.assert_allclose(lat.polygon_area, 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lat.polygon_inertia_area, 1.0 / 6.0, rtol=0, atol=1e-12)
    for k in range(lat.n_polygons):
        v = lat.polygon(k)
        assert len(v) == 4
        iy, ix = divmod(k, L)
        np.testing.assert_allclose(np.sort(v[:, 0]), [ix, ix, ix + 1, ix + 1], atol=1e-12)
        np.testing.assert_allclose(np.sort(v[:, 1]), [iy, iy, iy + 1, iy + 1], atol=1e-12)
    # beams join edge neighbours only (no diagonal: those touch at a point)
    np.testing.assert_allclose(lat.beam_l0, 1.0, atol=1e-12)
    np.testing.assert_allclose(lat.beam_S0, 1.0, atol=1e-12)
    # boundary polygons: the outer ring
    iy, ix = np.divmod(np.arange(L * L), L)
    ring = (ix == 0) | (iy == 0) | (ix == L - 1) | (iy == L - 1)
    np.testing.assert_array_equal(lat.polygon_boundary, ring)


def test_polygon_inertia_square_and_hexagon():
    # square of side s, rotated and shifted: A = s^2, J = s^4 / 6
    s, c0 = 2.0, np.array([3.0, -1.0])
    sq = c0 + (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * s / 2) @ rot2(0.3).T
    a, c, j = polygon_geometry(sq)
    assert abs(a - s**2) <= 1e-12 and np.abs(c - c0).max() <= 1e-12
    assert abs(j - s**4 / 6.0) <= 1e-12
    # regular hexagon of side h: A = 3 sqrt(3)/2 h^2, J = 5 sqrt(3)/8 h^4
    h, c0 = 1.3, np.array([0.5, 0.2])
    ang = 0.1 + np.arange(6) * np.pi / 3
    hexa = c0 + h * np.stack([np.cos(ang), np.sin(ang)], 1)
    a, c, j = polygon_geometry(hexa)
    assert abs(a - 1.5 * math.sqrt(3) * h**2) <= 1e-12 and np.abs(c - c0).max() <= 1e-12
    assert abs(j - 5.0 * math.sqrt(3) / 8.0 * h**4) <= 1e-12


# ================================================================ one beam
def test_beam_constants_are_the_timoshenko_element():
    """MODEL §2 constants: beta = 12 EI/((1+Phi) l^3) with Phi = 12 b/c, d l^2 the
    (4+Phi) EI/((1+Phi) l) diagonal entry; the Euler–Bernoulli limit G -> inf."""
    lat = build_lattice(Params(L=6, seed=1))
    E, G = 1e9, 5e8
    c = lat.beam_constants(E, G)
    l0, S0 = lat.beam_l0, lat.beam_S0
    I = S0**3 / 12.0
    Phi = 12.0 * E * I / (G * S0 * l0**2)
    np.testing.assert_allclose(Phi, 12.0 * c["b"] / c["c"], rtol=1e-13)
    for b in range(0, lat.n_beams, 5):
        K = ref.timoshenko_local_matrix(E, G, S0[b], I[b], l0[b])
        assert math.isclose(K[0, 0], c["D_b"][b], rel_tol=1e-13)
        assert math.isclose(K[1, 1], c["beta"][b], rel_tol=1e-13)
        assert math.isclose(K[2, 2], c["d"][b] * l0[b] ** 2, rel_tol=1e-13)
        assert math.isclose(K[2, 1], c["beta"][b] * l0[b] / 2, rel_tol=1e-13)
    eb = lat.beam_constants(E, 1e30)
    np.testing.assert_allclose(eb["beta"], 12 * E * I / l0**3, rtol=1e-12)
    np.testing.assert_allclose(eb["d"] * l0**2, 4 * E * I / l0, rtol=1e-12)


def _beam_forces(engine, q, eps=0.0):
    engine.set_q(np.asarray(q, float).reshape(2, 3))
    engine.compute_forces(eps)
    return engine.beam_end_forces()[0]            # (2, 3): on i, on j


def test_beam_forces_are_minus_K_q(pair):
    """Imposed stretch, transverse offsets and end rotations (each of the 6 DOFs) give
    Q = -K q of the 2D Timoshenko element. The corotational forces are nonlinear, so
    compare (a) the fourth-order central difference quotient at h = 1e-4 (truncation
    O(h^4) ~ 1e-16, round-off ~ 1e-16 / h ~ 1e-12) with -K to 1e-10, and (b) the forces
    at |q| = 1e-7 directly with -K q to 10 |q| / l0 (the size of the nonlinearity)."""
    e, layer = pair["engine"], pair["layer"]
    K = ref.beam_global_matrix(layer.E, layer.G, layer.S0[0], layer.I[0], layer.d0[0])
    h = 1e-4
    D = np.zeros((6, 6))
    for k in range(6):
        dq = np.eye(6)[k]
        f = lambda s: _beam_forces(e, s * dq).ravel()  # noqa: E731
        D[:, k] = (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)
    assert rel_err(D, -K) <= 1e-10, rel_err(D, -K)

    rng = np.random.default_rng(0)
    for _ in range(4):
        q = rng.uniform(-1e-7, 1e-7, 6)
        dev = rel_err(_beam_forces(e, q).ravel(), -K @ q)
        assert dev <= 10 * np.abs(q).max() / layer.l0[0], dev
        # the deviation is the quadratic term: it scales with |q|
        dev10 = rel_err(_beam_forces(e, 10 * q).ravel(), -K @ (10 * q))
        assert 5 * dev <= dev10 <= 20 * dev, (dev, dev10)


def test_beam_closed_forms_in_the_chord_frame(pair):
    """The three elementary deformations of MODEL §2, exact (finite) values."""
    e, layer = pair["engine"], pair["layer"]
    l0, Db, beta, dd = layer.l0[0], layer.Db[0], layer.beta[0], layer.d[0]
    n0 = layer.d0[0] / l0
    t0 = np.array([-n0[1], n0[0]])
    scale = Db * l0
    eps = 0.01
    l = l0 * (1 - eps)
    # stretch: j moved by s along the chord -> F_n = D_b (l0 + s - l), pulls i toward j
    s = 0.004
    f = _beam_forces(e, np.r_[0, 0, 0, s * n0, 0], eps)
    np.testing.assert_allclose(f[0], np.r_[Db * (l0 + s - l) * n0, 0.0], rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(f[1, :2], -f[0, :2])
    assert abs(f[1, 2]) <= 1e-12 * scale
    # end rotations only: Theta = phi; F_t = -(beta l/2)(th_i + th_j) along t,
    # M^i = -(beta l/2) l th_j + d l^2 (th_j - th_i)
    th_i, th_j = 0.003, -0.0012
    f = _beam_forces(e, [0, 0, th_i, 0, 0, th_j], eps)
    F_t = -(beta * l / 2) * (th_i + th_j)
    np.testing.assert_allclose(f[0, :2], Db * (l0 - l) * n0 + F_t * t0, rtol=0, atol=1e-12 * scale)
    assert math.isclose(f[0, 2], -(beta * l / 2) * l * th_j + dd * l * l * (th_j - th_i), rel_tol=1e-12)
    assert math.isclose(f[1, 2], -(beta * l / 2) * l * th_i + dd * l * l * (th_i - th_j), rel_tol=1e-12)
    # transverse offset w of j: the chord turns by alpha = atan(w / l0), Theta = -alpha
    w = 0.002
    f = _beam_forces(e, np.r_[0, 0, 0, w * t0, 0], eps)
    alpha = math.atan2(w, l0)
    ell = math.hypot(l0, w)
    n = (l0 * n0 + w * t0) / ell
    t = np.array([-n[1], n[0]])
    F_t = beta * l * alpha
    np.testing.assert_allclose(f[0, :2], Db * (ell - l) * n + F_t * t, rtol=0, atol=1e-12 * scale)
    M = (beta * l / 2) * l * alpha
    assert math.isclose(f[0, 2], M, rel_tol=1e-12) and math.isclose(f[1, 2], M, rel_tol=1e-12)


@pytest.mark.parametrize("theta, centre", [(0.3, (0.2, 1.7)), (-1.2, (5.0, -3.0)), (2.5, (1.1, 0.9))])
def test_rigid_motions_give_no_beam_force(pair, theta, centre):
    """A rigid translation and a finite rigid rotation of the pair (about any point, with
    phi = theta on both polygons) carry no beam force or torque; at imposed strain eps the
    forces of the rotated state are the unrotated ones turned by theta (objectivity)."""
    e, layer = pair["engine"], pair["layer"]
    scale = layer.Db[0] * layer.l0[0]
    tr = np.array([0.3, -0.2, 0.0, 0.3, -0.2, 0.0])
    f = _beam_forces(e, tr)
    assert np.abs(f[:, :2]).max() <= 1e-12 * scale and np.abs(f[:, 2]).max() <= 1e-12 * scale
    R = rot2(theta)
    c = np.asarray(centre)
    q = np.zeros((2, 3))
    for k in range(2):
        r0 = layer.r0[k]
        q[k, :2] = c + R @ (r0 - c) - r0
        q[k, 2] = theta
    f = _beam_forces(e, q)
    assert np.abs(f[:, :2]).max() <= 1e-12 * scale, f
    assert np.abs(f[:, 2]).max() <= 1e-12 * scale, f
    for eps in (0.01, -0.02):
        base = np.array([[1e-3, -2e-3, 4e-3], [-1e-3, 3e-3, -2e-3]])
        f0 = _beam_forces(e, base, eps)
        qr = np.zeros((2, 3))
        for k in range(2):
            r0 = layer.r0[k]
            qr[k, :2] = c + R @ (r0 + base[k, :2] - c) - r0
            qr[k, 2] = base[k, 2] + theta
        fr = _beam_forces(e, qr, eps)
        np.testing.assert_allclose(fr[:, :2], f0[:, :2] @ R.T, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(fr[:, 2], f0[:, 2], rtol=0, atol=1e-12 * scale)


def test_beam_moment_balance_and_reference(pair):
    """Finite random deformations: f_j = -f_i, M^i + M^j = l F_t (l = l0 (1 - eps), MODEL
    §2), and the numpy reference gives the same end forces."""
    e, layer = pair["engine"], pair["layer"]
    rng = np.random.default_rng(7)
    scale = layer.Db[0] * layer.l0[0]
    for _ in range(6):
        q = rng.uniform(-1e-2, 1e-2, (2, 3))
        eps = float(rng.uniform(-0.02, 0.04))
        f = _beam_forces(e, q, eps)
        np.testing.assert_array_equal(f[1, :2], -f[0, :2])
        d = layer.d0[0] + q[1, :2] - q[0, :2]
        n = d / np.hypot(*d)
        F_t = f[0, :2] @ np.array([-n[1], n[0]])
        l = layer.l0[0] * (1 - eps)
        assert abs(f[0, 2] + f[1, 2] - l * F_t) <= 1e-12 * max(abs(l * F_t), 1e-9 * scale)
        fr = ref.beam_forces(layer, q, eps)[0]
        np.testing.assert_allclose(f, fr, rtol=0, atol=1e-12 * np.abs(fr).max())


# ================================================================ Taichi vs numpy
def _reference_case(d, eps=2e-3):
    layer = d["layer"]
    q0, q1, intact, overlapped, opened = ref.perturbed_state(
        layer, np.random.default_rng(1), n_open=3, n_overlap=3)
    e = d["engine"]
    e.reset()
    e.set_q(q0, q1)
    e.set_intact(intact.astype(np.int32))
    e.compute_forces(eps)
    v = q1 / d["p"].dt
    out = {"F": e.forces(), "Fb": e.beam_end_forces(),
           "F_ref": ref.polygon_forces(layer, q0, v, eps, intact),
           "Fb_ref": ref.beam_forces(layer, q0, eps, intact) + ref.contact_forces(layer, q0, intact),
           "overlapped": overlapped, "opened": opened, "q0": q0, "intact": intact}
    e.reset()
    return out


def test_taichi_forces_equal_numpy_reference_f64(layer10):
    """Random small perturbations (|u|, |phi| <= 1e-3, with velocities) of an L = 10 layer
    with 6 broken beams, 3 of them pushed into overlap: every polygon's total force and
    torque, and every beam's (or contact's) end forces, agree to 1e-12."""
    lat, layer = layer10["lat"], layer10["layer"]
    # the reference rebuilt the geometry on its own: it matches the lattice
    assert np.abs(layer.r0 - lat.polygon_centroid).max() <= 1e-12
    np.testing.assert_array_equal(layer.free, ~lat.polygon_boundary)
    c = _reference_case(layer10)
    assert len(c["overlapped"]) == 3 and len(c["opened"]) == 3
    for b in c["overlapped"]:
        _, info = ref.contact_force_pair(layer, c["q0"], b, info=True)
        assert info["area"] > 1e-3 and len(info["crossings"]) == 2
        assert np.abs(c["Fb"][b]).max() > 0
    for b in c["opened"]:
        assert np.all(c["Fb"][b] == 0.0) and np.all(c["Fb_ref"][b] == 0.0)
    assert rel_err(c["F"][:, :2], c["F_ref"][:, :2]) <= 1e-12
    assert rel_err(c["F"][:, 2], c["F_ref"][:, 2]) <= 1e-12
    assert rel_err(c["Fb"][..., :2], c["Fb_ref"][..., :2]) <= 1e-12
    assert rel_err(c["Fb"][..., 2], c["Fb_ref"][..., 2]) <= 1e-12
    for b in c["overlapped"]:
        assert rel_err(c["Fb"][b], c["Fb_ref"][b]) <= 1e-12


def test_an_engine_loads_and_resets_its_fields_as_the_model_holds_them(layer10):
    """Engine._upload puts the static layer into the fields by one kernel (tables of
    columns) and Engine.reset the state: every field equals the model's array, padded
    with zeros to its capacity, in its precision (polygon_kick: dt^2 / 2m and dt^2 / 2J
    of the free polygons, 0 for the fixed ones; polygon_drag: gamma m / dt and gamma J /
    dt); the state is at rest, every beam
    intact, no break. Also for a layer without beams (one polygon), which steps."""
    e = layer10["engine"]
    m = e._store
    e.reset()
    for _, reals, ints in Engine.UPLOAD:
        for name in reals + ints:
            f = getattr(e, name)
            got = f.to_numpy()
            if name == "polygon_kick":                 # dt^2 / 2m, dt^2 / 2J of the free polygons
                free = np.asarray(m.polygon_free) != 0
                want = np.zeros((m.n_polygons, 2))
                want[free] = e.dt ** 2 / 2 / np.stack([m.polygon_mass, m.polygon_inertia], axis=1)[free]
                assert free.sum() > 0 and (~free).sum() > 0
                np.testing.assert_allclose(got[:len(want)], want, rtol=1e-15, atol=0, err_msg=name)
                assert not np.any(got[len(want):]), name
                continue
            if name == "polygon_drag":                 # gamma m / dt, gamma J / dt
                want = np.asarray(m.polygon_gamma)[:, None] / e.dt * np.stack([m.polygon_mass, m.polygon_inertia],
                                                                               axis=1)
                assert np.all(want > 0)
                np.testing.assert_allclose(got[:len(want)], want, rtol=1e-15, atol=0, err_msg=name)
                assert not np.any(got[len(want):]), name
                continue
            want = Engine.first_beams(m) if name == "polygon_first_beam" else np.asarray(getattr(m, name))
            assert got.shape[0] >= len(want), name
            np.testing.assert_array_equal(got[:len(want)], want.astype(got.dtype), err_msg=name)
            assert not np.any(got[len(want):]), name
    assert e.size.to_numpy().tolist() == [m.n_polygons, m.n_beams]
    for f in e.q + [e.polygon_force, e.slot_force, e.q_corrected]:
        assert not np.any(f.to_numpy())
    assert np.all(e.beam_intact.to_numpy() == 1) and np.all(np.isnan(e.beam_broken_at.to_numpy()))
    assert np.all(e.beam_broken_step.to_numpy() == -1) and not np.any(e.sample_broken.to_numpy())
    lone = voronoi_lattice(np.array([[0.5, 0.5]]), 1)
    assert (lone.n_polygons, lone.n_beams) == (1, 0)
    p = Params()
    et, tt = draw_thresholds(0, p)
    e1 = Engine(assemble([SampleSpec(p, lone, et, tt)]), p.dt)
    assert e1.beam_intact.to_numpy().tolist() == [0]      # no beam: its one padded slot is not a beam
    e1.advance(0, 5, 1e-6, 0.0)
    assert not np.any(e1.q[0].to_numpy())


F32_SCRIPT = r"""
import importlib.util, json, sys
import numpy as np
spec = importlib.util.spec_from_file_location("reference", sys.argv[1])
ref = importlib.util.module_from_spec(spec); sys.modules["reference"] = ref; spec.loader.exec_module(ref)
import taichi_shrink
taichi_shrink.init(arch="cpu", threads=2, precision="f32")
from taichi_shrink import Params
from taichi_shrink.engine import Engine, SampleSpec, assemble
from taichi_shrink.lattice import build_lattice, draw_thresholds
p = Params(L=10, seed=4, delta=0.3, precision="f32")
lat = build_lattice(p)
et, tt = draw_thresholds(lat.n_beams, p)
layer = ref.RefLayer.from_lattice(lat, p, et, tt)
e = Engine(assemble([SampleSpec(p, lat, et, tt)]), p.dt)
q0, q1, intact, ov, op = ref.perturbed_state(layer, np.random.default_rng(1), n_open=3, n_overlap=3)
e.set_q(q0, q1); e.set_intact(intact.astype(np.int32)); e.compute_forces(2e-3)
F, Fb = e.forces(), e.beam_end_forces()
Fr = ref.polygon_forces(layer, q0, q1 / p.dt, 2e-3, intact)
Fbr = ref.beam_forces(layer, q0, 2e-3, intact) + ref.contact_forces(layer, q0, intact)
rel = lambda a, b: float(np.abs(a - b).max() / np.abs(b).max())
print(json.dumps({"F": rel(F[:, :2], Fr[:, :2]), "M": rel(F[:, 2], Fr[:, 2]),
                  "Fb": rel(Fb[..., :2], Fbr[..., :2]), "Mb": rel(Fb[..., 2], Fbr[..., 2]),
                  "contact": max(rel(Fb[b], Fbr[b]) for b in ov)}))
"""


def test_taichi_forces_equal_numpy_reference_f32():
    """The same case in f32 (own process: Taichi is never reset inside pytest).

    Tolerance 2e-4 (max-norm): positions up to L = 10 and the chord d0 ~ 1 are stored
    with f32 round-off ~6e-8, and a beam force D_b (ell - l) is the difference of two
    such lengths for an elongation of ~1e-3, so its relative error is ~1e-4 at worst;
    about 2e-5 is measured."""
    path = Path(__file__).with_name("reference.py")
    r = subprocess.run([sys.executable, "-c", F32_SCRIPT, str(path)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    err = json.loads(r.stdout.strip().splitlines()[-1])
    assert max(err.values()) <= 2e-4, err
    assert max(err.values()) > 1e-9, err   # really f32


# ================================================================ statics
@pytest.fixture(scope="module")
def layer20(ti_f64):
    """An L = 20 layer of the default parameters with its engine and linear solution."""
    from taichi_shrink.simulation import Simulation
    p = Params(L=20)
    sim = Simulation(p)
    spec = sim.specs[0]
    layer = ref.RefLayer.from_lattice(spec.lattice, p, spec.eps_th, spec.theta_th)
    u1 = ref.static_solve(layer, ref.shrinkage_load(layer))   # response per unit strain
    return {"p": p, "sim": sim, "layer": layer, "u1": u1}


def _relax(e, eps, chunk=250, max_steps=20_000):
    """Dynamic relaxation at constant imposed strain until q changes by less than 1e-8
    (relative) over a chunk. Every mode decays at >= ~1e4 1/s (the substrate oscillator
    is critically damped at zeta = 1), i.e. by ~1e2 per chunk of 250 steps of 2e-6 s, so
    the distance to equilibrium is below the last change; the round-off floor of the
    change is ~2e-9 at eps = 1e-7."""
    e.reset()
    n, prev = 0, None
    while n < max_steps:
        e.advance(n, chunk, 0.0, eps)
        n += chunk
        q = e.get_q(0)
        if prev is not None and np.abs(q - prev).max() <= 1e-8 * np.abs(q).max():
            return q
        prev = q
    raise AssertionError(f"not relaxed after {max_steps} steps at strain {eps}")


def test_static_relaxation_equals_sparse_solve(layer20):
    """The relaxed displacement field of the dynamic engine at a small strain equals the
    direct sparse solve of K u = eps f1 (K: Timoshenko elements + substrate, boundary
    fixed; f1: shrinkage load per unit strain), to 1e-6.

    The corotational problem is nonlinear with relative corrections ~ |grad u| ~ eps,
    so it is checked (a) at eps = 1e-7, where that is 1e-7, and (b) at eps = +-1e-4 by
    the antisymmetric part (u(eps) - u(-eps)) / 2, whose correction is O(eps^2) ~ 1e-8."""
    sim, layer, u1 = layer20["sim"], layer20["layer"], layer20["u1"]
    e = sim.engine
    # the load: the engine's force at u = 0 is eps f1
    e.reset()
    e.compute_forces(1e-3)
    f1 = ref.shrinkage_load(layer)
    assert rel_err(e.forces(), 1e-3 * f1) <= 1e-12
    eps = 1e-7
    q = _relax(e, eps)
    assert rel_err(q, eps * u1) <= 1e-6, rel_err(q, eps * u1)
    e.compute_forces(eps)                                   # equilibrium reached
    assert np.abs(e.forces()[layer.free]).max() <= 1e-6 * np.abs(eps * f1).max()
    qp, qm = _relax(e, 1e-4), _relax(e, -1e-4)
    assert rel_err((qp - qm) / 2e-4, u1) <= 1e-6, rel_err((qp - qm) / 2e-4, u1)
    assert rel_err(qp, 1e-4 * u1) <= 1e-3              # the nonlinearity is ~eps, no more
    assert np.all(e.broken()[1] < 0)
    e.reset()


def test_onset_equals_static_prediction(layer20):
    """delta = 0, L = 20, default protocol 'rate': the first break of the dynamic run
    happens at the strain the static linear solution predicts (the first beam whose exact
    criterion, on the field eps u1 with l = l0 (1 - eps), reaches 1), within 1 %, and it
    is the same beam."""
    from taichi_shrink.simulation import simulate
    p, layer, u1 = layer20["p"], layer20["layer"], layer20["u1"]
    assert p.delta == 0.0 and np.all(layer.eps_th == p.eps_th)
    eps_b = ref.first_break_of_linear_field(layer, u1)
    first = int(np.argmin(eps_b))
    eps_pred = float(eps_b[first])
    res = simulate(p.replace(until=1.05 * eps_pred))
    got = res.onset_strain
    assert math.isfinite(got), f"no break up to 1.05 x the predicted onset {eps_pred:.6g}"
    beam = int(np.nanargmin(res.broken_at))
    assert abs(got / eps_pred - 1) <= 0.01, (got, eps_pred, beam, first)
    assert beam == first, (beam, first, got, eps_pred)


# ================================================================ substrate oscillator
def _trajectory(e, n_steps, q0):
    e.reset()
    e.set_intact(np.zeros(e.model.n_beams, np.int32))      # every beam broken
    e.set_q(q0)
    xs = np.empty((n_steps + 1, len(q0)))
    xs[0] = q0[:, 0]
    for n in range(1, n_steps + 1):
        e.advance(n - 1, 1, 0.0, 0.0)
        xs[n] = e.get_q(0)[:, 0]
    e.reset()
    return xs


def _zero_crossings(t, x):
    k = np.nonzero((x[:-1] > 0) != (x[1:] > 0))[0]
    return t[k] - x[k] * (t[k + 1] - t[k]) / (x[k + 1] - x[k])


def _extrema(t, x):
    """Local extrema of |x|, refined by a parabola through the three samples."""
    a = np.abs(x)
    k = np.nonzero((a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:]))[0] + 1
    y0, y1, y2 = a[k - 1], a[k], a[k + 1]
    s = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    dt = t[1] - t[0]
    return t[k] + s * dt, y1 - 0.25 * (y0 - y2) * s


@pytest.mark.parametrize("integrator", ["gear5", "verlet"])
def test_substrate_oscillator(oscillators, integrator):
    """One free polygon (all beams broken, contacts off), displaced and released:
    without damping it oscillates at omega_0 = sqrt(D_s / m) (period to 0.1 %); with
    zeta = 0.05 its amplitude decays as exp(-gamma t / 2), gamma = 2 zeta sqrt(D_s / m_mean)
    (rate to 1 %), at the damped frequency omega_0 sqrt(1 - zeta^2) (0.1 %)."""
    lat, ps, e = oscillators(integrator)
    p = ps[0]
    m = p.rho * 1.0 * lat.polygon_area[4]
    w0 = math.sqrt(p.D_s / m)
    T0 = 2 * math.pi / w0
    n_steps = int(12 * T0 / p.dt)
    q0 = np.zeros((18, 3))
    q0[4, 0] = q0[13, 0] = 1e-3
    xs = _trajectory(e, n_steps, q0)
    t = np.arange(n_steps + 1) * p.dt
    assert np.all(xs[:, [k for k in range(18) if k not in (4, 13)]] == 0)   # fixed ones stay put
    # undamped: zero crossings every T/2
    tc = _zero_crossings(t, xs[:, 4])
    T = 2 * np.polyfit(np.arange(len(tc)), tc, 1)[0]
    assert abs(T / T0 - 1) <= 1e-3, (T, T0)
    assert abs(np.abs(xs[:, 4]).max() / 1e-3 - 1) <= 1e-3          # no damping, no growth
    # damped
    zeta = ps[1].zeta
    gamma = 2 * zeta * math.sqrt(p.D_s / (p.rho * lat.polygon_area.mean()))
    te, ae = _extrema(t, xs[:, 13])
    rate = -np.polyfit(te, np.log(ae), 1)[0]
    assert abs(rate / (gamma / 2) - 1) <= 1e-2, (rate, gamma / 2)
    tc = _zero_crossings(t, xs[:, 13])
    Td = 2 * np.polyfit(np.arange(len(tc)), tc, 1)[0]
    assert abs(Td / (T0 / math.sqrt(1 - zeta**2)) - 1) <= 1e-3, (Td, T0)


# ================================================================ breaking
def test_beam_breaks_when_its_criterion_reaches_one(layer10):
    """Fast loading (1e-5 strain per step) of the L = 10 layer: at every step around the
    first breaks, the beams the engine breaks are exactly those whose (reference)
    criterion on the engine's own state reaches 1 — no step late, no step early — and
    broken_at is that step's imposed strain."""
    e, layer = layer10["engine"], layer10["layer"]
    per_step = 1e-5
    e.reset()
    e.advance(0, 5000, per_step)
    _, steps = e.broken()
    assert (steps >= 0).any(), "nothing broke"
    n_first = int(steps[steps >= 0].min())
    assert n_first > 100
    e.reset()
    n0 = n_first - 30
    e.advance(0, n0, per_step)
    intact = np.ones(layer.nb, bool)
    checked = 0
    for n in range(n0 + 1, n_first + 200):
        e.advance(n - 1, 1, per_step)
        q = e.get_q(0)
        eps = n * per_step
        at, st = e.broken()
        new = intact & (st == n)
        crit = ref.criterion(layer, q, eps, tension_only=True)
        sure = np.abs(crit - 1.0) > 1e-9
        want = intact & (crit >= 1.0)
        np.testing.assert_array_equal(new[sure], want[sure], err_msg=f"step {n}")
        assert np.all(at[new] == eps)
        assert np.all(st[intact & ~new] == -1)
        checked += int(new.sum())
        intact &= ~new
    assert checked >= 2, checked
    assert int(np.nonzero(~intact)[0].size) == checked
    e.reset()


def _beam_state(layer, b, qi, qj, eps):
    """Beam b's chord d, ell, l and Theta^i, Theta^j (MODEL §2) for the states qi, qj of
    its polygons at imposed strain eps, from numpy's arctan2."""
    d0 = layer.d0[b]
    d = d0 + qj[:2] - qi[:2]
    alpha = ref._wrap(np.arctan2(d[1], d[0]) - np.arctan2(d0[1], d0[0]))
    return d, float(np.hypot(*d)), layer.l0[b] * (1.0 - eps), qi[2] - alpha, qj[2] - alpha


def _moved_criterion(layer, q, eps, b, du_i, du_j, t_i, t_j, d_len):
    """The criterion (MODEL §4, tension only) of beam b after polygon i moved by du_i and
    turned by t_i, j by du_j and t_j, and its natural length shrank by d_len more [cm]."""
    qi, qj = q[layer.bi[b]].copy(), q[layer.bj[b]].copy()
    qi[:2] += du_i
    qj[:2] += du_j
    qi[2] += t_i
    qj[2] += t_j
    _, ell, l, th_i, th_j = _beam_state(layer, b, qi, qj, eps + d_len / layer.l0[b])
    eps_b = max((ell - l) / l, 0.0)
    return (eps_b / layer.eps_th[b]) ** 2 + max(abs(th_i), abs(th_j)) / layer.theta_th[b]


@pytest.mark.parametrize("seed, below", [(0, 1.0), (1, 1.0), (2, 1.0), (3, 0.5)])
def test_a_beam_moved_within_its_check_allowance_holds(layer10, seed, below):
    """The allowance of the one-launch kernels' breaking check (physics.check_allowance):
    on a random deformed L = 10 layer, for every intact beam below its threshold, moves
    that spend the allowance W [cm] (the path S_i + S_j of the two polygons, |du_x| +
    |du_y| each, plus arm times their turns, plus the shrinkage l0 d_eps of the natural
    length) in the directions that raise the criterion most (the ends pulled apart along
    the chord, the chord turned, the polygons turned away from it) and in random ones
    leave the reference criterion below ``below`` (1: the breaking threshold; 0.5: the
    fast-forward's watch); a beam at or above it has none; and the allowance is not
    vanishingly small: far below it, it is at least a tenth of the pure stretch that
    brings the criterion to ``below``."""
    e, layer = layer10["engine"], layer10["layer"]
    rng = np.random.default_rng(seed)
    eps = 0.018
    q0 = rng.uniform(-2e-3, 2e-3, (layer.n, 3)) * layer.free[:, None]
    q0[:, 2] *= 10.0                                     # turns of up to 0.02 rad: Theta up to ~Theta_th
    e.reset()
    e.set_q(q0)
    arm = 0.8
    W = e.check_allowances(eps, arm, below)
    crit = ref.criterion(layer, q0, eps)
    assert (crit < below).sum() > 50 and (crit >= below).sum() > 0 and (crit > 0.8 * below).sum() > 5
    assert np.all(W[crit >= below] == 0.0) and np.all(W >= 0.0)
    n0 = layer.d0 / np.linalg.norm(layer.d0, axis=1)[:, None]
    worst = 0.0
    for b in np.nonzero(W > 0)[0]:
        d, ell, l, th_i, th_j = _beam_state(layer, b, q0[layer.bi[b]], q0[layer.bj[b]], eps)
        n = d / ell
        t = np.array([-n[1], n[0]])
        sg_i = 1.0 if th_i >= 0 else -1.0
        sg_j = 1.0 if th_j >= 0 else -1.0
        w = W[b]
        for split in np.concatenate([np.eye(5), rng.dirichlet(np.ones(5), 12)]):
            s_i, s_j, turn_i, turn_j, d_len = w * split
            for dir_i, dir_j in ((-n, n), (t * sg_i, -t * sg_i), (-t * sg_j, t * sg_j),
                                 tuple(rng.normal(size=(2, 2)))):
                du_i = s_i * dir_i / np.abs(dir_i).sum()           # |du|_1 = s
                du_j = s_j * dir_j / np.abs(dir_j).sum()
                c = _moved_criterion(layer, q0, eps, b, du_i, du_j, sg_i * turn_i / arm, sg_j * turn_j / arm, d_len)
                worst = max(worst, c)
                assert c < below, (b, crit[b], w, split)
        if crit[b] < 0.5 * below:
            # the pure stretch along the chord that brings the criterion to `below`
            theta = max(abs(th_i), abs(th_j)) / layer.theta_th[b]
            stretch = l * (1.0 + layer.eps_th[b] * math.sqrt(max(below - theta, 0.0))) - ell
            assert w >= 0.1 * min(stretch, 0.01 * l), (b, crit[b], w, stretch)
    assert worst > 0.5 * below                          # the moves did push criteria up
    e.reset()


def test_thresholds_uniform_on_their_intervals():
    """eps_th and Theta_th independent and uniform on mean (1 -+ delta) (Kolmogorov–Smirnov)."""
    for seed in (0, 5):
        p = Params(delta=0.5, seed=seed)
        eps, theta = draw_thresholds(20_000, p)
        for x, mean in ((eps, p.eps_th), (theta, p.theta_th_rad)):
            lo, hi = mean * 0.5, mean * 1.5
            assert x.min() >= lo and x.max() <= hi
            assert scipy.stats.kstest(x, scipy.stats.uniform(loc=lo, scale=hi - lo).cdf).pvalue > 1e-3
        assert abs(np.corrcoef(eps, theta)[0, 1]) < 5 / math.sqrt(len(eps))
    # the same seed gives the same thresholds; delta = 0 gives equal thresholds
    np.testing.assert_array_equal(draw_thresholds(100, Params(delta=0.5, seed=5))[0],
                                  draw_thresholds(100, Params(delta=0.5, seed=5))[0])
    eps, theta = draw_thresholds(1000, Params(delta=0.0, seed=3))
    assert np.all(eps == 0.03) and np.all(theta == math.radians(3.0))


def test_tension_only_switch_on_a_compressed_beam(oscillators, grid3):
    """Centre square pushed left by 0.035 (> eps_th = 0.03): its left beam is compressed
    by 3.5 %, its right beam stretched by 3.5 %, the upper and lower ones bent by 2°
    (< 3°). With tension_only the compressed beam survives; without, it breaks too."""
    lat = grid3["lat"]
    left, right = beam_index(lat, 3, 4), beam_index(lat, 4, 5)
    # tension_only = True: the gear5 oscillator engine, sample 0 (polygons 0..8)
    _, _, e_t = oscillators("gear5")
    e_c = grid3["engine"]                                      # tension_only = False
    outcome = {}
    for name, e in (("tension_only", e_t), ("both", e_c)):
        e.reset()
        q = np.zeros((e.model.n_polygons, 3))
        q[4, 0] = -0.035
        e.set_q(q)
        e.step(0.0, 1)
        outcome[name] = set(np.nonzero(e.broken()[1][:lat.n_beams] == 1)[0].tolist())
        e.reset()
    assert outcome["tension_only"] == {right}
    assert outcome["both"] == {left, right}
    # the reference criterion says the same
    layer = grid3["layer"]
    q = np.zeros((9, 3))
    q[4, 0] = -0.035
    for to, want in ((True, {right}), (False, {left, right})):
        assert set(np.nonzero(ref.criterion(layer, q, 0.0, to) >= 1)[0].tolist()) == want


# ================================================================ contacts
def _contact(e, lat, b, q5):
    e.reset()
    intact = np.ones(lat.n_beams, np.int32)
    intact[b] = 0
    e.set_intact(intact)
    q = np.zeros((9, 3))
    q[5] = q5
    e.set_q(q)
    e.compute_forces(0.0)
    f = e.beam_end_forces()[b]
    e.reset()
    return f, q


def two_squares_contact(Y: float, q5) -> tuple[np.ndarray, np.ndarray, float]:
    """The closed form of test_contact_of_two_squares: squares 4 = [1,2]^2 and 5 =
    [2,3]x[1,2], 5 moved by ``q5`` = (-0.1, 0.05, 0) overlap 0.1 x 0.95, their boundaries
    cross at (2, 1.05) and (1.9, 2), and the force on 5 is Y A_ov (1/R_4 + 1/R_5) along the
    normal of that line, applied at its middle. Returns the end forces (F_x, F_y, M) on 4
    and on 5, and the force's size."""
    A = 0.1 * 0.95
    R = 1.0 / math.sqrt(math.pi)
    p1, p2 = np.array([2.0, 1.05]), np.array([1.9, 2.0])
    line = (p2 - p1) / np.hypot(*(p2 - p1))
    normal = np.array([line[1], -line[0]])
    assert normal[0] > 0                               # from 4 toward 5
    F = Y * A * (2.0 / R) * normal
    mid = 0.5 * (p1 + p2)
    c4, c5 = np.array([1.5, 1.5]), np.array([2.5, 1.5]) + np.asarray(q5, float)[:2]
    return np.r_[-F, ref._cross(mid - c4, -F)], np.r_[F, ref._cross(mid - c5, F)], float(np.abs(F).max())


def test_contact_of_two_squares(grid3):
    """Squares 4 = [1,2]^2 and 5 = [2,3]x[1,2], beam broken; square 5 moved by (-0.1, 0.05):
    overlap 0.1 x 0.95, boundaries cross at (2, 1.05) and (1.9, 2); the force on 5 is
    Y A_ov (1/R_4 + 1/R_5) along the normal of that line, applied at its middle."""
    lat, e, layer, p = grid3["lat"], grid3["engine"], grid3["layer"], grid3["p"]
    b = beam_index(lat, 4, 5)
    f, q = _contact(e, lat, b, [-0.1, 0.05, 0.0])
    want_i, want_j, size = two_squares_contact(p.Y, q[5])
    np.testing.assert_allclose(f[1], want_j, rtol=0, atol=1e-12 * size)
    np.testing.assert_allclose(f[0], want_i, rtol=0, atol=1e-12 * size)
    # a rotated overlap against the reference
    f, q = _contact(e, lat, b, [-0.06, 0.03, 0.08])
    fr, info = ref.contact_force_pair(layer, q, b, info=True)
    assert info["area"] > 0.02 and len(info["crossings"]) == 2
    np.testing.assert_allclose(f, fr, rtol=0, atol=1e-12 * np.abs(fr).max())
    # separated, or just touching: no force
    for q5 in ([0.01, 0.05, 0.0], [0.0, 0.0, 0.0], [0.002, -0.3, 0.001]):
        f, _ = _contact(e, lat, b, q5)
        assert np.all(f == 0.0), (q5, f)


def shuffled_q(lat, rng, shift, turn):
    """(N, 3) q with the free polygons shifted (normal, sd ``shift`` [cm]) and turned
    (normal, sd ``turn`` [rad]) at random; boundary polygons at rest."""
    free = ~lat.polygon_boundary
    q = np.zeros((lat.n_polygons, 3))
    q[free, :2] = rng.normal(0.0, shift, (free.sum(), 2))
    q[free, 2] = rng.normal(0.0, turn, free.sum())
    return q


def contact_end_forces(e, q):
    """(B, 2, 3) end forces of every beam of engine ``e`` at ``q`` with all beams broken
    (contacts only); the engine is reset afterwards."""
    e.reset()
    e.set_q(q)
    e.set_intact(np.zeros(e.model.n_beams, np.int32))
    e.compute_forces(0.0)
    fb = e.beam_end_forces()
    e.reset()
    return fb


def test_every_contact_of_a_shuffled_layer_equals_the_reference(layer10):
    """Every beam of the L = 10 layer broken and the free polygons shifted (|u| ~ 0.04)
    and turned (|phi| ~ 0.03) at random, so that neighbours overlap in every geometry the
    lattice has: for each pair whose boundaries cross twice, the contact end forces equal
    the numpy reference (vertices of each polygon inside the other plus boundary
    crossings, not Sutherland-Hodgman) to 1e-10; pairs the reference finds apart get no
    force beyond rounding slivers."""
    lat, layer, e = layer10["lat"], layer10["layer"], layer10["engine"]
    q = shuffled_q(lat, np.random.default_rng(7), 0.04, 0.03)
    fb = contact_end_forces(e, q)
    checked = apart = 0
    scale = max(np.abs(fb).max(), 1e-300)
    for b in range(lat.n_beams):
        fr, info = ref.contact_force_pair(layer, q, b, info=True)
        if info["area"] > 1e-8 and len(info["crossings"]) == 2:
            checked += 1
            assert rel_err(fb[b], fr) <= 1e-10, (b, fb[b], fr)
        elif info["area"] == 0.0:
            apart += 1
            assert np.abs(fb[b]).max() <= 1e-9 * scale, (b, fb[b])
    assert checked >= 40 and apart >= 40, (checked, apart)


@pytest.mark.parametrize("shift", [0.0, 0.01])
@pytest.mark.parametrize("turn", [0.003, 0.03, 0.3, 1.0])
def test_no_overlapping_pair_is_skipped_by_the_contact_bound(layer10, turn, shift):
    """Engine.may_touch skips the exact overlap for pairs it proves apart. With every beam
    broken, turns of every size up to |phi| ~ 1 rad and no shift (neighbours touch
    along their edges, and overlap only where a turn swings an edge's end into the
    neighbour) or small ones (|u| ~ 0.01: cracks barely open or closed), every pair the
    numpy reference finds overlapping gets the reference's force: a pair wrongly
    skipped would get none. Three seeds each. Unshifted, the edges of neighbours cross
    at angles ~ |phi|, which makes the crossings ill-conditioned by ~1/|phi|: there the
    forces agree to 1e-7 instead of 1e-10."""
    lat, layer, e = layer10["lat"], layer10["layer"], layer10["engine"]
    tol = 1e-10 if shift > 0 else 1e-7
    overlapping = 0
    for seed in range(3):
        q = shuffled_q(lat, np.random.default_rng(100 + seed), shift, turn)
        fb = contact_end_forces(e, q)
        for b in range(lat.n_beams):
            fr, info = ref.contact_force_pair(layer, q, b, info=True)
            if info["area"] > 1e-12:
                overlapping += 1
                assert np.abs(fb[b]).max() > 0.0, (b, info["area"])
                if info["area"] > 1e-8 and len(info["crossings"]) == 2:
                    assert rel_err(fb[b], fr) <= tol, (b, fb[b], fr)
    assert overlapping >= 100, overlapping


@pytest.mark.parametrize("shift, turn, seed", [(0.04, 0.03, 7), (0.2, 0.05, 5), (0.01, 1.0, 100)])
def test_a_contact_is_the_same_whether_the_pieces_around_the_edge_settle_it_or_not(layer10, shift,
                                                                                    turn, seed):
    """Engine.overlap_force clips only the polygons' pieces around their shared edge
    (four vertices each) and clips the whole polygons where the pieces' overlap reaches
    a piece's cut or is empty. On shuffled layers (shifts up to ~0.2, several of the
    shortest edges; turns up to ~1 rad) all three cases occur (Engine.contact_pieces),
    pieces never overlap where the polygons do not, and every overlapping pair gets the
    numpy reference's force (whole polygons, no pieces) to 1e-10 whichever way it went;
    at turns ~1 rad some polygons overlap away from their pieces altogether."""
    lat, layer, e = layer10["lat"], layer10["layer"], layer10["engine"]
    q = shuffled_q(lat, np.random.default_rng(seed), shift, turn)
    e.reset()
    e.set_q(q)
    codes = e.contact_pieces()
    e.reset()
    fb = contact_end_forces(e, q)
    seen = {0: 0, 1: 0, 2: 0}
    for b in range(lat.n_beams):
        fr, info = ref.contact_force_pair(layer, q, b, info=True)
        if codes[b] != 0:
            assert info["area"] > 0.0, (b, codes[b])
        if info["area"] > 1e-8 and len(info["crossings"]) == 2:
            seen[int(codes[b])] += 1
            assert rel_err(fb[b], fr) <= 1e-10, (b, codes[b], fb[b], fr)
    assert seen[1] >= 40 and seen[2] >= 10, seen
    if turn >= 1.0:
        assert seen[0] >= 5, seen


def test_a_polygons_turn_has_libms_cos_and_sin_to_two_units_of_the_last_place(ti_f64):
    """physics.turn_cos_sin (the contacts' polygon turns) sums Taylor series below
    SMALL_TURN: at 200,001 turns across [-0.2, 0.2] rad, at SMALL_TURN and a few ulps
    either side of it, and down to 1e-300 rad, cos and sin are numpy's (libm's) to 2
    units in the last place of each value (equal, where it is below 1e-290) (the series one term shorter misses that
    near SMALL_TURN); beyond SMALL_TURN they are libm's exactly."""
    phi = np.concatenate([np.linspace(-0.2, 0.2, 200001), SMALL_TURN * (1.0 + np.array([-4e-16, 0.0, 4e-16])),
                          -SMALL_TURN * (1.0 + np.array([-4e-16, 0.0, 4e-16])), [-1.0, 0.7, 3.0, 0.0],
                          np.geomspace(1e-300, 1e-3, 61), -np.geomspace(1e-300, 1e-3, 61)])
    turn = ti.field(ti.f64, len(phi))
    cos_sin = ti.Vector.field(2, ti.f64, len(phi))
    turn.from_numpy(phi)

    @ti.kernel
    def evaluate():
        for k in turn:
            c, s = turn_cos_sin(turn[k])
            cos_sin[k] = ti.Vector([c, s])

    evaluate()
    out = cos_sin.to_numpy()
    for k, exact in enumerate((np.cos(phi), np.sin(phi))):
        # Taichi flushes subnormal numbers to zero in this process, np.spacing's among them
        tiny = np.abs(exact) < 1e-290
        assert np.array_equal(out[tiny, k], exact[tiny])
        err = np.abs(out[~tiny, k] - exact[~tiny]) / np.spacing(np.abs(exact[~tiny]))
        assert err.max() <= 2.0, (k, phi[~tiny][np.argmax(err)], err.max())
    big = np.abs(phi) >= SMALL_TURN
    assert np.array_equal(out[big, 0], np.cos(phi[big])) and np.array_equal(out[big, 1], np.sin(phi[big]))


def test_the_chord_rotation_is_numpys_arctan2_to_two_units_of_the_last_place(ti_f64):
    """physics.chord_angle (every intact beam's chord rotation) sums a six-term series of
    atan(y/x) below CHORD_SHORT and a ten-term one below CHORD_LONG: at 400,001 ratios
    y/x across [-0.15, 0.15], at both thresholds and a few ulps either side, down to
    1e-300, at chords of lengths 1e-3 to 10 and beyond a quarter turn, it is numpy's
    arctan2 to 2 units in the last place (the six-term series one term shorter misses
    that near CHORD_SHORT); outside CHORD_LONG it is libm's exactly."""
    edges = np.array([CHORD_SHORT, CHORD_LONG])[:, None] * (1.0 + np.array([-4e-16, 0.0, 4e-16]))
    z = np.concatenate([np.linspace(-0.15, 0.15, 400001), edges.ravel(), -edges.ravel(),
                        np.geomspace(1e-300, 1e-2, 61), -np.geomspace(1e-300, 1e-2, 61), [0.0]])
    x = np.resize([1.0, 1e-3, 0.37, 10.0], len(z))
    yx = np.stack([z * x, x], axis=1)
    yx = np.concatenate([yx, [[1.0, -1.0], [-1.0, -0.01], [2.0, 0.01], [0.0, -1.0], [-3.0, 0.0]]])
    exact = np.arctan2(yx[:, 0], yx[:, 1])
    args = ti.Vector.field(2, ti.f64, len(yx))
    angle = ti.field(ti.f64, len(yx))
    args.from_numpy(yx)

    @ti.kernel
    def evaluate():
        for k in args:
            angle[k] = chord_angle(args[k][0], args[k][1])

    evaluate()
    out = angle.to_numpy()
    tiny = np.abs(exact) < 1e-290                  # Taichi flushes subnormals here, np.spacing's too
    assert np.array_equal(out[tiny], exact[tiny])
    err = np.abs(out[~tiny] - exact[~tiny]) / np.spacing(np.abs(exact[~tiny]))
    assert err.max() <= 2.0, (yx[~tiny][np.argmax(err)], err.max())
    ratio = np.abs(yx[:, 0]) / np.where(yx[:, 1] > 0, yx[:, 1], np.nan)
    libm = ~(ratio < CHORD_LONG)
    assert libm.sum() >= 1000 and np.array_equal(out[libm], exact[libm])


def test_the_shared_edge_of_each_beam_is_found_among_the_polygon_edges(layer10):
    """Model.beam_edge_i and beam_edge_j name the edges of polygons i and j that are the
    beam's shared Voronoi edge (the contact's pieces surround them; j's clips first), and
    every other vertex of i (of j) lies behind (ahead of) that edge along its normal by
    the stored margin."""
    lat = layer10["lat"]
    m = assemble([SampleSpec(layer10["p"], lat, np.ones(lat.n_beams), np.ones(lat.n_beams))])
    off = lat.polygon_vert_offset
    for b in range(lat.n_beams):
        i, j = lat.beam_i[b], lat.beam_j[b]
        for poly, k in ((i, m.beam_edge_i[b]), (j, m.beam_edge_j[b])):
            V = lat.polygon_verts[off[poly]:off[poly + 1]]
            ends = {tuple(np.round(V[k], 12)), tuple(np.round(V[(k + 1) % len(V)], 12))}
            assert ends == {tuple(np.round(x, 12)) for x in lat.beam_edge[b]}, (b, poly)
        n = m.beam_gap_axis[b]
        for side, poly, sign in ((0, i, 1.0), (1, j, -1.0)):
            W = lat.polygon_verts[off[poly]:off[poly + 1]]
            proj = sign * (W @ n)
            lead = sign * (lat.beam_edge[b] @ n)
            others = [x for w, x in zip(W, proj) if np.min(np.hypot(*(lat.beam_edge[b] - w).T)) > 1e-9]
            assert m.beam_gap_margin[b, side] == pytest.approx(lead.max() - max(others), abs=1e-12)
            assert m.beam_gap_margin[b, side] > 0.0


@pytest.mark.parametrize("turn", [0.003, 0.03, 0.3, 1.0])
def test_the_contact_bound_is_never_below_the_exact_reach(layer10, turn):
    """Engine.contact_reach (the bound by which may_touch skips a pair) is at least the
    exact reach of polygon i past polygon j along the rest normal n of their edge,
    max_i(v . n) - min_j(v . n) over the turned and shifted vertices (numpy), for every
    beam of the L = 10 layer, turns up to ~1 rad; and for small turns it is close to it
    (the bound is what makes the skip worth having)."""
    lat, layer, e = layer10["lat"], layer10["layer"], layer10["engine"]
    m = e.model
    slack = []
    for seed in range(3):
        q = shuffled_q(lat, np.random.default_rng(200 + seed), 0.01, turn)
        e.reset()
        e.set_q(q)
        bound = e.contact_reach()
        e.reset()
        for b in range(lat.n_beams):
            n = m.beam_gap_axis[b]
            P = ref.current_vertices(layer, q, lat.beam_i[b])
            Q = ref.current_vertices(layer, q, lat.beam_j[b])
            exact = (P @ n).max() - (Q @ n).min()
            assert bound[b] >= exact - 1e-12, (b, bound[b], exact)
            slack.append(bound[b] - exact)
    if turn <= 0.003:
        assert np.median(slack) <= 1e-4, np.median(slack)


@pytest.mark.parametrize("L, seed, side_needed", [(12, 0, 0), (10, 12, 1)])
def test_the_contact_bound_holds_where_a_vertex_other_than_the_edge_ends_leads(ti_f64, L, seed, side_needed):
    """Layers whose polygons have vertices barely behind a shared edge (smallest stored
    margins): one polygon of each such beam turned alone through -0.6..0.6 rad. In the
    first layer on polygon i's side, in the second on j's, a vertex other than the edge's
    ends then leads the reach by more than the ends' own bound allows (checked here in
    numpy), and Engine.contact_reach stays at or above the exact reach (numpy)."""
    p = Params(L=L, seed=seed)
    lat = build_lattice(p)
    et, tt = draw_thresholds(lat.n_beams, p)
    layer = ref.RefLayer.from_lattice(lat, p, et, tt)
    e = make_engine(lat, p, eps_th=et, theta_th=tt)
    m = e.model
    free = ~lat.polygon_boundary
    ends_bound_short = [0, 0]
    for side, sign in ((0, 1.0), (1, -1.0)):
        poly = (lat.beam_i, lat.beam_j)[side]
        chosen = [b for b in np.argsort(m.beam_gap_margin[:, side]) if free[poly[b]]][:6]
        for b in chosen:
            n = m.beam_gap_axis[b]
            arm, t = m.beam_gap_arm[b, side], m.beam_gap_turn[b, 2 * side:2 * side + 2]
            for phi in np.linspace(-0.6, 0.6, 49):
                q = np.zeros((lat.n_polygons, 3))
                q[poly[b], 2] = phi
                e.set_q(q)
                bound = e.contact_reach()[b]
                P = ref.current_vertices(layer, q, lat.beam_i[b])
                Q = ref.current_vertices(layer, q, lat.beam_j[b])
                exact = (P @ n).max() - (Q @ n).min()
                assert bound >= exact - 1e-12, (b, side, phi, bound, exact)
                # how far the turned polygon leads beyond its rest support (the edge's ends),
                # against the bound the ends alone would give
                W = (P, Q)[side]
                lead = (sign * (W @ n)).max() - (sign * (lat.beam_edge[b] @ n)).max()
                ends_only = max(sign * phi * t[0], sign * phi * t[1]) + arm * phi * phi * (0.5 + abs(phi) / 6)
                ends_bound_short[side] += lead > ends_only + 1e-12
    assert ends_bound_short[side_needed] > 0, ends_bound_short


def test_the_benchmarks_lean_numpy_bond_step_is_the_reference_step_without_contacts():
    """`taichi-shrink bench --baseline`'s lean numpy rotational-bond step (reference.BondStep:
    bincount gathers, one arctan2 per beam, the Gear predictor as a matrix product) follows
    the reference's own composition step by step: polygon_forces without contacts, the Gear
    corrector of benchmark_step, the breaking rule; same states to 1e-12 relative, the same
    beams broken, on a perturbed L = 10 layer loaded near its breaking strain."""
    p = Params(L=10, seed=3)
    lat = build_lattice(p)
    layer = ref.RefLayer.from_lattice(lat, p)
    q0 = np.random.default_rng(5).uniform(-2e-3, 2e-3, (layer.n, 3)) * layer.free[:, None]
    eps = 0.9 * p.eps_th
    intact = np.ones(layer.nb, bool)
    lean = ref.BondStep(lat, p, q0, intact)
    r = [q0.copy()] + [np.zeros_like(q0) for _ in range(5)]
    inv_m = np.stack([1 / layer.mass, 1 / layer.mass, 1 / layer.J], axis=1)
    free = layer.free[:, None]
    for _ in range(40):
        r0, r1, r2, r3, r4, r5 = r
        pr = [r0 + r1 + r2 + r3 + r4 + r5, r1 + 2 * r2 + 3 * r3 + 4 * r4 + 5 * r5,
              r2 + 3 * r3 + 6 * r4 + 10 * r5, r3 + 4 * r4 + 10 * r5, r4 + 5 * r5, r5]
        F = ref.polygon_forces(layer, pr[0], pr[1] / p.dt, eps, intact, contacts=False)
        corr = F * inv_m * (p.dt * p.dt / 2) - pr[2]
        r = [np.where(free, pk + c * corr, rk) for pk, c, rk in zip(pr, ref.GEAR_C, r)]
        intact &= ~(ref.criterion(layer, r[0], eps, p.tension_only) >= 1.0)
        lean.step(eps)
        np.testing.assert_array_equal(lean.intact, intact)
        for k in range(6):
            np.testing.assert_allclose(lean.r[k], r[k], rtol=1e-12, atol=1e-12 * np.abs(r[k]).max())
    assert 0 < (~intact).sum() < layer.nb                       # breaking active, not all at once
