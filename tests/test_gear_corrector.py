"""The Gear corrector's coefficients, the time-step bound and eps = s t (MODEL.md §5, §2).

* §5: one Gear step of the engine, on every path that steps a layer (team kernel,
  wavefront kernel, Engine.step), equals the Pascal predictor and the corrector
  r_k = p_k + c_k (a dt^2/2 - p_2), c = (3/16, 251/360, 1, 11/18, 1/6, 1/60), written here
  in numpy with the force of tests/reference.py at the predicted state.
* §5: "stability needs omega_max dt <~ 0.2-0.3": the default time step against the
  reference's stiffest mode, Model.omega_max (the bound behind the warning about a too
  large dt) against that mode, and the warning against the Gear step's own stability
  limit (the spectral radius of its amplification matrix, in numpy).
* §2/§5: a plain rate run's history and breaks follow eps = s t, t = n dt.
"""

import logging
import math

import numpy as np
import pytest

import reference as ref
import taichi_shrink as ts
from taichi_shrink import Params
from taichi_shrink.engine import Engine, SampleSpec, assemble
from taichi_shrink.engine import engine as engine_module
from taichi_shrink.lattice import build_lattice, draw_thresholds
from taichi_shrink.simulation import Simulation, simulate
from workers import THREADS

#: MODEL.md §5: Gear's fifth-order corrector for velocity-dependent forces (Allen & Tildesley)
GEAR_C = (3.0 / 16.0, 251.0 / 360.0, 1.0, 11.0 / 18.0, 1.0 / 6.0, 1.0 / 60.0)
#: the imposed strain of the one step
STEP_EPS = 0.01


@pytest.fixture(autouse=True)
def _fresh_taichi(ti_f64):
    """A fresh Taichi runtime for every test, as in test_run.py: the kernels of the k-th
    engine of a runtime are then the same from run to run, and Taichi's offline cache
    serves them instead of compiling them anew."""
    ts.init(arch="cpu", threads=THREADS, precision="f64", force=True)
    yield


def gear_matrix(h: float, gamma_dt: float) -> np.ndarray:
    """One Gear step (MODEL §5: Pascal predictor, then r_k = p_k + c_k (a dt^2/2 - p_2)) of
    the damped oscillator x'' = -omega^2 x - gamma x' on the scaled derivatives r_k =
    x^(k) dt^k / k!, as the 6 x 6 matrix; h = omega dt. Here a dt^2/2 = -(h^2/2) p_0 -
    (gamma dt / 2) p_1."""
    pascal = np.array([[math.comb(m, k) for m in range(6)] for k in range(6)], float)
    acc = np.array([-h * h / 2.0, -gamma_dt / 2.0, -1.0, 0.0, 0.0, 0.0])   # a dt^2/2 - p_2
    return (np.eye(6) + np.outer(GEAR_C, acc)) @ pascal


# ================================================================ one Gear step (§5)
@pytest.fixture(scope="module")
def one_step(ti_f64):
    """A random L = 6 layer (zeta = 1, intact beams, no contacts), random scaled derivatives
    r_k ~ 10^(-3-k) on its free polygons (zero on the fixed ones), and the state after one
    Gear step at STEP_EPS computed in numpy: (params, lattice, layer, r, expected)."""
    p = Params(L=6, seed=4, zeta=1.0, contacts=False)
    lat = build_lattice(p)
    layer = ref.RefLayer.from_lattice(lat, p)
    free = layer.free
    rng = np.random.default_rng(7)
    r = [np.where(free[:, None], rng.uniform(-1.0, 1.0, (lat.n_polygons, 3)) * 10.0 ** (-3 - k), 0.0)
         for k in range(6)]
    # predictor: Pascal's triangle on the free polygons (fixed ones are never moved)
    pred = [np.where(free[:, None], sum(math.comb(m, k) * r[m] for m in range(k, 6)), r[k]) for k in range(6)]
    # force and torque at the predicted state; the velocity (damping) from p_1 = v dt
    force = ref.polygon_forces(layer, pred[0], pred[1] / p.dt, STEP_EPS, contacts=False)
    inertia = np.stack([layer.mass, layer.mass, layer.J], axis=1)
    delta = np.where(free[:, None], force * p.dt ** 2 / (2.0 * inertia) - pred[2], 0.0)
    expected = [pred[k] + GEAR_C[k] * delta for k in range(6)]
    # the damping is a large part of the force here, so the velocity it is taken at matters
    drag = layer.gamma * layer.mass[free, None] * pred[1][free, :2] / p.dt
    assert np.abs(drag).max() > 0.3 * np.abs(force[free, :2]).max()
    # and the fixed polygons feel a force, so that integrating them would move them
    assert np.abs(force[~free]).max() > 0.1 * np.abs(force[free]).max()
    return p, lat, layer, r, expected


def _load(eng, r):
    """Put the scaled derivatives r (model order) into the engine, every beam intact."""
    state = eng.state_arrays()
    for k in range(6):
        state[f"q{k}"] = r[k]
    state["beam_intact"][:] = 1
    eng.set_state_arrays(state)


def _assert_one_gear_step(eng, layer, expected, what):
    """The engine's six scaled derivatives equal ``expected`` on the free polygons to 1e-12
    of max |r_k| (each k), and are exactly zero on the fixed ones."""
    free = layer.free
    for k in range(6):
        got = eng.get_q(k)
        scale = np.abs(expected[k]).max()
        # forces are differences of positions ~L = 6 cm (rounded to ~1e-15 cm) times
        # stiffnesses ~1e9 dyn/cm: ~1e-13 of the force, measured 4e-14 of max |r_k|.
        # c_0 = 3/20 instead of 3/16 moves r_0 by ~4e-4 of max |r_0|
        err = np.abs(got[free] - expected[k][free]).max() / scale
        assert err <= 1e-12, (what, k, err)
        np.testing.assert_array_equal(got[~free], 0.0)


@pytest.mark.parametrize("path", ["team", "wave", "step"])
def test_one_gear_step_is_the_pascal_predictor_and_the_model_corrector(one_step, monkeypatch, path):
    """One engine step from random scaled derivatives (Engine.advance on the team kernel, on
    the wavefront kernel; Engine.step and Engine.advance with one launch per kernel) equals
    the numpy Gear step of MODEL §5 (Pascal predictor, reference force at the predicted
    state, c = 3/16 ... 1/60) to 1e-12 of max |r_k| for each k; the fixed polygons stay
    exactly at zero."""
    p, lat, layer, r, expected = one_step
    if path == "wave":     # the wavefront kernel on a small layer: blocks of 4 polygons, 2 steps deep
        monkeypatch.setattr(engine_module, "WAVE_L2_FACTOR", 0)
        monkeypatch.setattr(engine_module, "WAVE_BLOCK", 4)
        monkeypatch.setattr(engine_module, "WAVE_DEPTH", 2)
    serial = path != "step"
    eng = Engine(assemble([SampleSpec(p, lat, *draw_thresholds(lat.n_beams, p))]), p.dt, "gear5",
                 contacts=False, serial=serial)
    assert eng.serial == serial and eng.wave == (path == "wave")
    if path == "step":
        _load(eng, r)
        eng.step(STEP_EPS, 1)
        _assert_one_gear_step(eng, layer, expected, "step")
    _load(eng, r)
    eng.advance(0, 1, STEP_EPS, 0.0)              # step 1 at strain 0 + 1 * STEP_EPS
    _assert_one_gear_step(eng, layer, expected, path)


# ================================================================ time-step bound (§5)
@pytest.fixture(scope="module")
def default_layer(ti_f64):
    """The default layer (Params(): L = 80), its model and the reference's stiffest omega
    (scipy's eigsh, the largest eigenvalue to rounding)."""
    p = Params()
    lat = build_lattice(p)
    layer = ref.RefLayer.from_lattice(lat, p)
    omega, _ = ref.stiffest_mode(layer)
    model = assemble([SampleSpec(p, lat, *draw_thresholds(lat.n_beams, p))])
    return p, lat, layer, omega, model


def test_default_time_step_is_inside_the_gear_stability_range(default_layer):
    """omega dt of the default layer's stiffest mode (reference eigenproblem) at Params().dt
    is at most 0.15: MODEL §5's stability range starts at 0.2, and 25 % below it leaves
    room for other seeds and sizes (0.104-0.108 at L = 40 and 80, benchmarks/omega_max.py);
    measured 0.106."""
    p, _, _, omega, _ = default_layer
    assert omega * p.dt <= 0.15, omega * p.dt


def test_omega_max_bounds_the_stiffest_mode_from_above(default_layer):
    """Model.omega_max (documented as an upper bound of the highest angular frequency) is at
    least the reference's stiffest omega (eigsh, converged to rounding) and at most
    3 times it, so that the bound is not vacuous; measured 1.76 omega."""
    _, _, _, omega, model = default_layer
    w = model.omega_max()
    assert omega <= w <= 3.0 * omega, (w, omega)


def test_a_time_step_without_the_warning_is_a_stable_gear_step(default_layer, caplog):
    """The largest dt at which a Simulation of the default layer does not warn about the
    time step (omega_max dt = 0.5, checked on both sides of it) gives the stiffest mode
    (reference) a Gear step whose amplification matrix (numpy) has spectral radius <= 1,
    undamped and with the layer's damping: the warning comes before the instability."""
    p, lat, layer, omega, model = default_layer
    edge = 0.5 / model.omega_max()
    for factor, warns in ((1.0 - 1e-9, False), (1.0 + 1e-6, True)):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="taichi_shrink.simulation"):
            Simulation(p.replace(dt=edge * factor), [lat])
        said = any("omega_max * dt" in rec.getMessage() for rec in caplog.records)
        assert said == warns, factor
    h = omega * edge
    for gamma_dt in (0.0, layer.gamma * edge):
        radius = np.abs(np.linalg.eigvals(gear_matrix(h, gamma_dt))).max()
        # the undamped Gear step loses stability at omega dt ~ 0.31 (radius 1 + 8e-7 at
        # 0.325); here h = 0.285 (measured) and the radius 1 - 8e-7, far from the
        # eigenvalues' rounding (~1e-15)
        assert radius <= 1.0, (h, gamma_dt, radius)
    # and the matrix shows the instability past that limit (so the check above can fail)
    assert np.abs(np.linalg.eigvals(gear_matrix(0.35, 0.0))).max() > 1.0 + 1e-6


# ================================================================ eps = s t (§2, §5)
def test_rate_run_history_and_breaks_follow_eps_equals_s_t(ti_f64):
    """A plain rate run (elastic_speedup = 1, L = 6): every history row has time = step dt
    and strain = strain_rate time (1e-12 relative); the rows are step 0, the first step
    whose strain n s dt reaches each k record_every, and the first to reach until; each
    broken beam's broken_at = s dt broken_step (1e-12 relative)."""
    p = Params(L=6, seed=1, delta=0.3, until=0.03, strain_rate=2.0, record_every=1e-3, elastic_speedup=1.0)
    res = simulate(p)
    h = res.data.history
    step, time, strain = h["step"], h["time"], h["strain"]
    # 1e-12: the package forms n (s dt) and n dt, the test s (n dt): a few roundings apart
    np.testing.assert_allclose(time, step * p.dt, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(strain, p.strain_rate * time, rtol=1e-12, atol=0.0)
    per_step = p.strain_rate * p.dt

    def first_step(target):      # smallest n with n s dt >= target, as the strain is formed
        n = math.ceil(target / per_step)
        while n > 0 and (n - 1) * per_step >= target:
            n -= 1
        while n * per_step < target:
            n += 1
        return n

    k_last = math.ceil(p.until / p.record_every - 1e-9) - 1       # the last k with k record_every < until
    want = [0] + [first_step(k * p.record_every) for k in range(1, k_last + 1)] + [first_step(p.until)]
    np.testing.assert_array_equal(step, want)
    assert res.data.attrs["steps"] == want[-1]
    broken_at, broken_step = res.data.beams["broken_at"], res.data.beams["broken_step"]
    broken = np.isfinite(broken_at)
    assert 0 < broken.sum() < broken.size                          # a run with cracks
    np.testing.assert_allclose(broken_at[broken], per_step * broken_step[broken], rtol=1e-12, atol=0.0)
    assert np.all((broken_step[broken] >= 1) & (broken_step[broken] <= want[-1]))
