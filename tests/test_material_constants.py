"""Material constants, contact candidates and irreversible breaking (MODEL.md §2, §3, §4).

The other engine tests run at E = Y = 1e9 and G = E/2, where E, Y and G are
interchangeable in the code. Here every constant has its own, non-default value
(E = 1.3e9, G = 3e8, Y = 2.5e9, D_s = 2e8, rho = 3, zeta = 0.4; a beam with G = E/4),
and the engine (through Params and Simulation) is compared with the independent numpy
reference (tests/reference.py, which rebuilds every constant from the Params it is given
and the raw lattice geometry) and with closed forms:

* §2/§3: all forces and torques of a perturbed, cracked layer with overlapping broken pairs;
  the two-squares contact F = Y A_ov (1/R_i + 1/R_j); the Jacobian of one beam = -K of the
  textbook Timoshenko element at G = E/4.
* §3: contacts only between neighbours whose beam is broken (an overlapping intact pair
  gets its beam force only), and the ``contacts`` switch.
* §4: broken beams stay broken, and carry no force, after the strain is brought back
  down so that their criterion falls below 1.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from taichi_shrink import Params
from taichi_shrink.engine import Engine, SampleSpec, assemble
from taichi_shrink.lattice import voronoi_lattice
from taichi_shrink.simulation import Simulation
from test_mechanics import HUGE, beam_index, rel_err, square_lattice, two_squares_contact

#: the distinct, non-default constants (CGS); E, G, Y, D_s, rho, zeta all differ from
#: their defaults and from each other's usual relations (G != E/2, Y != E)
CONSTANTS = dict(E=1.3e9, G=3e8, Y=2.5e9, D_s=2e8, rho=3.0, zeta=0.4)
EPS = 2e-3          # imposed strain of the force comparison (as test_mechanics)
#: the tolerance of test_mechanics::test_taichi_forces_equal_numpy_reference_f64 (max-norm,
#: relative): f64 round-off of a beam force D_b (ell - l), the difference of lengths ~1 for
#: an elongation ~1e-3, is ~1e-13 of it; ~1e-14 is measured
TOL = 1e-12
#: the engines step on a team of one thread: results do not depend on it (Engine), and a
#: team of two spinning threads is ~100 times slower when other work shares the cores
TEAM = 1


@pytest.fixture(scope="module")
def layer(ti_f64):
    """An L = 10 layer (a = 0.8, delta = 0.3) of the distinct constants, built by
    Simulation from Params (the public path of the constants into the engine), and the
    reference layer rebuilt from the same lattice, parameters and thresholds."""
    p = Params(L=10, seed=4, delta=0.3, **CONSTANTS)
    sim = Simulation(p, team=TEAM)
    spec = sim.specs[0]
    lay = ref.RefLayer.from_lattice(spec.lattice, p, spec.eps_th, spec.theta_th)
    return {"p": p, "sim": sim, "lat": spec.lattice, "layer": lay, "engine": sim.engine}


def _case(e, layer, p):
    """The perturbed state of test_mechanics' reference comparison (3 broken pairs opened,
    3 pushed into overlap, random displacements, turns and velocities) on engine ``e``:
    the state and the engine's polygon forces and beam end forces."""
    q0, q1, intact, overlapped, opened = ref.perturbed_state(
        layer, np.random.default_rng(1), n_open=3, n_overlap=3)
    e.reset()
    e.set_q(q0, q1)
    e.set_intact(intact.astype(np.int32))
    e.compute_forces(EPS)
    out = {"F": e.forces(), "Fb": e.beam_end_forces(), "q0": q0, "v": q1 / p.dt, "intact": intact,
           "overlapped": overlapped, "opened": opened}
    e.reset()
    return out


@pytest.fixture(scope="module")
def case(layer):
    return _case(layer["engine"], layer["layer"], layer["p"])


def _reference_forces(lay, c, contacts=True):
    F = ref.polygon_forces(lay, c["q0"], c["v"], EPS, c["intact"], contacts=contacts)
    Fb = ref.beam_forces(lay, c["q0"], EPS, c["intact"])
    if contacts:
        Fb = Fb + ref.contact_forces(lay, c["q0"], c["intact"])
    return F, Fb


def test_reference_takes_its_constants_from_the_params_not_from_the_engine(layer):
    """tests/reference.py imports nothing of the package, and its layer's constants for
    the distinct Params are the MODEL §1–3 formulas evaluated here on the literal numbers
    (D_b = E S0/l0, beta and d of the Timoshenko element with G, m = rho A, gamma =
    2 zeta sqrt(D_s/m_mean), Y (1/R_i + 1/R_j)); the package's lattice geometry agrees
    with the reference's own shoelace (1e-12)."""
    tree = ast.parse(Path(ref.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not any(m.startswith("taichi") for m in imported), imported
    lay, lat = layer["layer"], layer["lat"]
    E, G, Y, Ds, rho, zeta = (CONSTANTS[k] for k in ("E", "G", "Y", "D_s", "rho", "zeta"))
    assert (lay.E, lay.G, lay.Ds) == (E, G, Ds)
    np.testing.assert_allclose(lay.area, lat.polygon_area, rtol=1e-12)
    np.testing.assert_allclose(lay.r0, lat.polygon_centroid, rtol=0, atol=1e-12)
    # the closed forms, rtol 1e-13 (a few roundings of the same formulas)
    np.testing.assert_allclose(lay.mass, rho * lay.area, rtol=1e-13)
    assert math.isclose(lay.gamma, 2 * zeta * math.sqrt(Ds / (rho * lay.area.mean())), rel_tol=1e-13)
    np.testing.assert_allclose(lay.Db, E * lay.S0 / lay.l0, rtol=1e-13)
    R = np.sqrt(lay.area / math.pi)
    np.testing.assert_allclose(lay.contact_k, Y * (1 / R[lay.bi] + 1 / R[lay.bj]), rtol=1e-13)
    for b in range(0, lay.nb, 7):
        K = ref.timoshenko_local_matrix(E, G, lay.S0[b], lay.S0[b] ** 3 / 12, lay.l0[b])
        assert math.isclose(lay.beta[b], K[1, 1], rel_tol=1e-13)
        assert math.isclose(lay.d[b] * lay.l0[b] ** 2, K[2, 2], rel_tol=1e-13)


def test_engine_forces_equal_reference_with_distinct_constants(layer, case):
    """test_mechanics' Taichi-vs-numpy comparison at E = 1.3e9, G = 3e8, Y = 2.5e9,
    D_s = 2e8, rho = 3, zeta = 0.4: every polygon's force and torque and every beam's
    (contact's) end forces equal the reference to 1e-12 (max-norm relative, as there; the
    intact beams also against their own scale); a reference built with E and Y swapped,
    G = E/2, or any one constant at its default differs by more than 1e-6 (rho, the
    least: 2e-4 measured), so each constant is really tested."""
    lay, lat, p, c = layer["layer"], layer["lat"], layer["p"], case
    F_ref, Fb_ref = _reference_forces(lay, c)
    assert len(c["overlapped"]) == 3 and len(c["opened"]) == 3
    for b in c["overlapped"]:
        _, info = ref.contact_force_pair(lay, c["q0"], b, info=True)
        assert info["area"] > 1e-3 and len(info["crossings"]) == 2
        assert rel_err(c["Fb"][b], Fb_ref[b]) <= TOL
    for b in c["opened"]:
        assert np.all(c["Fb"][b] == 0.0) and np.all(Fb_ref[b] == 0.0)
    assert rel_err(c["F"][:, :2], F_ref[:, :2]) <= TOL
    assert rel_err(c["F"][:, 2], F_ref[:, 2]) <= TOL
    assert rel_err(c["Fb"][..., :2], Fb_ref[..., :2]) <= TOL
    assert rel_err(c["Fb"][..., 2], Fb_ref[..., 2]) <= TOL
    ib = c["intact"]
    assert rel_err(c["Fb"][ib][..., :2], Fb_ref[ib][..., :2]) <= TOL
    assert rel_err(c["Fb"][ib][..., 2], Fb_ref[ib][..., 2]) <= TOL
    # each constant matters: wrong constants give a reference far from the engine
    wrong = {"E<->Y": dict(E=CONSTANTS["Y"], Y=CONSTANTS["E"]), "G=E/2": dict(G=CONSTANTS["E"] / 2)}
    wrong.update({f"{k} default": {k: getattr(Params(), k)} for k in CONSTANTS})
    for name, change in wrong.items():
        bad = ref.RefLayer.from_lattice(lat, p.replace(**change), lay.eps_th, lay.theta_th)
        Fw, Fbw = _reference_forces(bad, c)
        dev = max(rel_err(c["F"][:, :2], Fw[:, :2]), rel_err(c["F"][:, 2], Fw[:, 2]),
                  rel_err(c["Fb"][..., :2], Fbw[..., :2]), rel_err(c["Fb"][..., 2], Fbw[..., 2]))
        assert dev > 1e-6, (name, dev)


def test_overlapping_intact_pairs_get_only_their_beam_force(layer, case):
    """MODEL §3, candidates = neighbours whose beam is broken: in the same state many
    intact neighbours overlap (reference polygon intersection area > 0); each gets
    exactly the reference's beam force (1e-12 of the beam forces' scale), although the
    contact force it would get as a candidate is above 1e-6 of that scale for some."""
    lay, c = layer["layer"], case
    Fb_beam = ref.beam_forces(lay, c["q0"], EPS, c["intact"])
    scale = np.abs(Fb_beam).max()
    n_overlap, strong = 0, 0
    for b in np.nonzero(c["intact"])[0]:
        fc, info = ref.contact_force_pair(lay, c["q0"], b, info=True)
        if info["area"] > 0.0:
            n_overlap += 1
            strong += np.abs(fc).max() > 1e-6 * scale
            assert np.abs(c["Fb"][b] - Fb_beam[b]).max() <= TOL * scale, (b, c["Fb"][b], Fb_beam[b])
    assert n_overlap >= 10 and strong >= 5, (n_overlap, strong)


def test_contacts_switch_off_gives_overlapping_broken_pairs_no_force(layer):
    """Params(contacts=False) through Simulation: in the same state the overlapping
    broken pairs get exactly zero force, and every polygon's force equals the reference
    without contacts (1e-12), which differs from the one with contacts by > 1e-3."""
    p = layer["p"].replace(contacts=False)
    sim = Simulation(p, team=TEAM)
    lat, lay = sim.specs[0].lattice, layer["layer"]
    np.testing.assert_array_equal(lat.polygon_verts, layer["lat"].polygon_verts)
    c = _case(sim.engine, lay, p)
    F_ref, Fb_ref = _reference_forces(lay, c, contacts=False)
    F_on, _ = _reference_forces(lay, c, contacts=True)
    for b in c["overlapped"]:
        assert ref.contact_force_pair(lay, c["q0"], b, info=True)[1]["area"] > 1e-3
        assert np.all(c["Fb"][b] == 0.0), (b, c["Fb"][b])
    assert rel_err(c["F"][:, :2], F_ref[:, :2]) <= TOL
    assert rel_err(c["F"][:, 2], F_ref[:, 2]) <= TOL
    assert rel_err(c["Fb"], Fb_ref) <= TOL
    assert rel_err(F_on, F_ref) > 1e-3


PAIR_E, PAIR_G = 1.6e9, 4e8      # the one-beam case: G = E/4, neither is a default


@pytest.fixture(scope="module")
def few(ti_f64):
    """One engine for a batch of two few-body samples with their own constants: the 3 x 3
    unit squares (polygons 0-8, beams 0-11) with CONSTANTS, and two polygons joined by
    one oblique beam (polygons 9, 10, beam 12) with E = 1.6e9, G = E/4. Thresholds
    HUGE (nothing breaks); every polygon gets forces (fixed ones included)."""
    lat3 = square_lattice(3)
    lat2 = voronoi_lattice(np.array([[0.7, 0.6], [1.5, 1.3]]), 2)
    assert lat2.n_polygons == 2 and lat2.n_beams == 1
    p3, p2 = Params(L=3, **CONSTANTS), Params(E=PAIR_E, G=PAIR_G)
    specs = [SampleSpec(p, lat, np.full(lat.n_beams, HUGE), np.full(lat.n_beams, HUGE))
             for p, lat in ((p3, lat3), (p2, lat2))]
    e = Engine(assemble(specs), p3.dt, "gear5", True, True, team=TEAM)
    return {"engine": e, "lat3": lat3, "p3": p3, "layer3": ref.RefLayer.from_lattice(lat3, p3),
            "lat2": lat2, "layer2": ref.RefLayer.from_lattice(lat2, p2)}


def _few_forces(e, q, intact, eps=0.0):
    """(B, 2, 3) beam end forces of the batched few-body engine at q (11, 3)."""
    e.reset()
    e.set_intact(np.asarray(intact, np.int32))
    e.set_q(np.asarray(q, float))
    e.compute_forces(eps)
    fb = e.beam_end_forces()
    e.reset()
    return fb


def test_contact_of_two_squares_with_Y_not_E(few):
    """test_mechanics' two-squares closed form at Y = 2.5e9 != E = 1.3e9: squares 4 and 5
    of a 3 x 3 lattice, their beam broken, 5 moved by (-0.1, 0.05): the force on 5 is
    Y A_ov (1/R_4 + 1/R_5) (A_ov = 0.1 x 0.95, R = 1/sqrt(pi)) along the normal of the
    line through (2, 1.05) and (1.9, 2), at its middle, to 1e-12; its intact beams carry
    the reference's beam forces (1e-12)."""
    e, lat, layer = few["engine"], few["lat3"], few["layer3"]
    b = beam_index(lat, 4, 5)
    intact = np.ones(e.model.n_beams, bool)
    intact[b] = False
    q = np.zeros((11, 3))
    q[5] = [-0.1, 0.05, 0.0]
    fb = _few_forces(e, q, intact)
    want_i, want_j, size = two_squares_contact(2.5e9, q[5])
    np.testing.assert_allclose(fb[b, 1], want_j, rtol=0, atol=1e-12 * size)
    np.testing.assert_allclose(fb[b, 0], want_i, rtol=0, atol=1e-12 * size)
    want = ref.beam_forces(layer, q[:9], 0.0, intact[:12])
    others = np.nonzero(intact[:12])[0]
    assert np.abs(want[others]).max() > 0
    np.testing.assert_allclose(fb[others], want[others], rtol=0, atol=1e-12 * np.abs(want).max())


def test_beam_jacobian_is_minus_K_at_G_a_quarter_of_E(few):
    """One oblique beam with E = 1.6e9, G = E/4 = 4e8 (neither default, G != E/2): the
    fourth-order central difference Jacobian (h = 1e-4: truncation ~1e-16, round-off
    ~1e-12) of the engine's end forces equals -K of reference.beam_global_matrix(1.6e9,
    4e8, ...) (the textbook Timoshenko element) to 1e-10, as test_beam_forces_are_minus_K_q;
    -K at G = E/2 is more than 1e-3 away."""
    e, layer = few["engine"], few["layer2"]
    S0, d0 = layer.S0[0], layer.d0[0]
    K = ref.beam_global_matrix(PAIR_E, PAIR_G, S0, S0 ** 3 / 12.0, d0)
    intact = np.ones(e.model.n_beams, bool)
    h = 1e-4
    D = np.zeros((6, 6))
    for k in range(6):
        def f(s):
            q = np.zeros((11, 3))
            q[9:] = (s * np.eye(6)[k]).reshape(2, 3)
            return _few_forces(e, q, intact)[12].ravel()
        D[:, k] = (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)
    assert rel_err(D, -K) <= 1e-10, rel_err(D, -K)
    K_half = ref.beam_global_matrix(PAIR_E, PAIR_E / 2, S0, S0 ** 3 / 12.0, d0)
    assert rel_err(D, -K_half) > 1e-3, rel_err(D, -K_half)


def test_broken_beams_stay_broken_when_the_strain_comes_back_down(layer):
    """MODEL §4, irreversibility: loaded at 1e-5 strain per step until a few beams broke,
    then unloaded at the same rate to 0.3 of that strain and held there (the layer
    relaxes: kinetic energy tiny), the broken beams' reference criterion on the engine's
    state is below 1, yet they keep broken_at and broken_step and stay unflagged;
    their end forces are exactly zero (no overlap there: reference area 0), every
    polygon's force equals the reference with those beams broken (1e-12), and healed
    they would carry forces of the order of the largest force."""
    e, lay, p = layer["engine"], layer["layer"], layer["p"]
    per = 1e-5
    e.reset()
    n = 0
    while n < 6000:
        e.advance(n, 50, per)
        n += 50
        if (e.broken()[1] >= 0).any():
            break
    e.advance(n, 50, per)                       # a few more breaks
    n += 50
    at, st = e.broken()
    broken = st >= 0
    assert 2 <= broken.sum() <= 0.2 * lay.nb, broken.sum()
    eps_hi = n * per
    assert np.all(at[broken] <= eps_hi) and np.all(np.isnan(at[~broken]))
    crit_hi = ref.criterion(lay, e.get_q(0), eps_hi)
    assert crit_hi[broken].max() > 1.0         # healed, some would break again here
    # down: eps_m = eps_hi - (m - n) per at steps m = n+1 ... n+ramp, then held
    n_lo = int(round(0.3 * n))
    eps_lo = n_lo * per
    ramp = n - n_lo
    e.advance(n, ramp, -per, eps_hi + n * per)
    e.advance(n + ramp, 3000, 0.0, eps_lo)
    q, v = e.get_q(0), e.get_q(1) / p.dt
    at2, st2 = e.broken()
    np.testing.assert_array_equal(st2[broken], st[broken])
    np.testing.assert_array_equal(at2[broken], at[broken])
    flags = e.beams_in_model_order(e.beam_intact.to_numpy())
    assert np.all(flags[broken] == 0)
    crit = ref.criterion(lay, q, eps_lo)
    assert crit[broken].max() < 1.0, crit[broken]
    assert e.kinetic_energy()[0] < 1e-9          # relaxed (erg; ~1e-15 measured)
    intact = ~broken
    e.compute_forces(eps_lo)
    F, Fb = e.forces(), e.beam_end_forces()
    e.reset()
    for b in np.nonzero(broken)[0]:
        assert ref.contact_force_pair(lay, q, b, info=True)[1]["area"] == 0.0
        assert np.all(Fb[b] == 0.0), (b, Fb[b])
    F_ref = ref.polygon_forces(lay, q, v, eps_lo, intact)
    assert rel_err(F, F_ref) <= TOL, rel_err(F, F_ref)
    healed = ref.beam_forces(lay, q, eps_lo)[broken]
    assert np.abs(healed).max() > 0.1 * np.abs(F_ref).max()
