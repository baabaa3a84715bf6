"""Order of accuracy of the integrators on the damped substrate oscillator (closed form)."""

import math

import numpy as np

from taichi_shrink import Params
from taichi_shrink.engine import Engine, SampleSpec, assemble
from taichi_shrink.lattice import draw_thresholds, voronoi_lattice


def _oscillator_error(integrator: str, dt: float, zeta: float = 0.3) -> float:
    seeds = np.array([[x + 0.5, y + 0.5] for y in range(3) for x in range(3)])
    lat = voronoi_lattice(seeds, 3)
    p = Params(L=3, a=0.0, zeta=zeta, dt=dt, integrator=integrator, contacts=False)
    eps_th, theta_th = draw_thresholds(lat.n_beams, p)
    eng = Engine(assemble([SampleSpec(p, lat, eps_th, theta_th)]), dt, integrator, contacts=False, serial=True)
    eng.set_intact(np.zeros(lat.n_beams, np.int32))        # only the substrate acts
    x0 = 1e-3
    q0 = np.zeros((9, 3))
    q0[4, 0] = x0
    eng.set_q(q0)
    m = p.rho * 1.0
    w0 = math.sqrt(p.D_s / m)
    gamma = 2 * zeta * w0
    wd = math.sqrt(w0**2 - gamma**2 / 4)
    if integrator == "gear5":   # start the Gear history on the exact trajectory (x'' etc.)
        # derivatives of x(t) at t = 0 from x'' = -w0^2 x - gamma x'
        d = [x0, 0.0]
        for _ in range(4):
            d.append(-w0**2 * d[-2] - gamma * d[-1])
        for k, f in enumerate(eng.q):
            a = np.zeros((9, 3))
            a[4, 0] = d[k] * dt**k / math.factorial(k)
            f.from_numpy(a)
    T = 2 * (2 * math.pi / wd)
    n = int(round(T / dt))
    eng.advance(0, n, 0.0, 0.0)
    t = n * dt
    exact = math.exp(-gamma * t / 2) * (x0 * math.cos(wd * t) + gamma / 2 * x0 / wd * math.sin(wd * t))
    return abs(eng.get_q(0)[4, 0] - exact) / x0


def test_gear5_is_high_order_with_velocity_dependent_damping(ti_f64):
    e1 = _oscillator_error("gear5", 4e-6)
    e2 = _oscillator_error("gear5", 2e-6)
    order = math.log2(e1 / e2)
    assert e2 < 1e-7
    assert order > 4.5, (e1, e2, order)   # measured: 5.03


def test_verlet_converges(ti_f64):
    e1 = _oscillator_error("verlet", 4e-6)
    e2 = _oscillator_error("verlet", 2e-6)
    assert math.log2(e1 / e2) > 0.9
    assert e2 < 1e-2


def _top_mode_error(omega_dt: float, periods: float = 2.0, L: int = 10) -> float:
    """Free, damped oscillation of a random lattice's stiffest mode, integrated by the
    engine (intact beams, substrate, damping; no shrinkage, no contacts) with the time
    step dt = omega_dt / omega_max, against the closed form. The mode comes from the
    reference's linearised stiffness K (numpy): K v = omega^2 M v on the free polygons.
    Damping is -gamma M v for every degree of freedom, so the mode stays a mode and x(t)
    is the damped oscillator's solution. Returns the error relative to the start amplitude."""
    import reference as ref
    from taichi_shrink.lattice import build_lattice

    p = Params(L=L, seed=1, contacts=False)
    lat = build_lattice(p)
    layer = ref.RefLayer.from_lattice(lat, p)
    w, mode = ref.stiffest_mode(layer, dense=True)
    dt = omega_dt / w
    mode *= 1e-8 / np.abs(mode).max()      # 1e-8 cm (rad): linear to ~1e-8

    eps_th, theta_th = draw_thresholds(lat.n_beams, p)
    eng = Engine(assemble([SampleSpec(p, lat, eps_th, theta_th)]), dt, "gear5", contacts=False, serial=True)
    gamma = layer.gamma
    wd = math.sqrt(w**2 - gamma**2 / 4)
    d = [1.0, 0.0]                         # x^(k)(0) of x'' = -w^2 x - gamma x', x(0) = 1
    for _ in range(4):
        d.append(-w**2 * d[-2] - gamma * d[-1])
    for k, f in enumerate(eng.q):
        f.from_numpy(mode * d[k] * dt**k / math.factorial(k))
    eng.q_corrected.copy_from(eng.q[0])
    n = int(round(periods * 2 * math.pi / wd / dt))
    eng.advance(0, n, 0.0, 0.0)
    t = n * dt
    x = math.exp(-gamma * t / 2) * (math.cos(wd * t) + gamma / (2 * wd) * math.sin(wd * t))
    return float(np.abs(eng.get_q(0) - x * mode).max() / np.abs(mode).max())


def test_gear5_integrates_the_lattice_stiffest_mode_at_the_sweep_time_step(ti_f64):
    # omega_max dt of L = 40 and 80 layers (`python benchmarks/omega_max.py`, seeds 0, 1):
    # 0.104-0.108 at the default dt = 2e-6 s, 0.207-0.216 at the paper recipe's 4e-6 s
    # (render/paper.toml). A small layer's stiffest mode at omega dt = 0.22 and 0.11
    # follows the closed form, with the error falling at the integrator's order.
    e_recipe = _top_mode_error(0.22)
    e_default = _top_mode_error(0.11)
    assert e_recipe < 1e-4, e_recipe       # measured: ~2e-5
    assert math.log2(e_recipe / e_default) > 4.5, (e_recipe, e_default)   # measured: ~5


def test_gear5_predictor_is_pascals_triangle_on_the_free_polygons(ti_f64):
    """Engine.predict (the Gear predictor, as repeated sums) sets each scaled derivative
    q_k to sum over m >= k of C(m, k) q_m, to the rounding of such sums, on every free
    polygon of a 4 x 4 layer whose six derivatives are random; the fixed polygons and the
    fifth derivative keep their values exactly."""
    seeds = np.array([[x + 0.5, y + 0.5] for y in range(4) for x in range(4)])
    lat = voronoi_lattice(seeds, 4)
    p = Params(L=4, a=0.0, contacts=False)
    eng = Engine(assemble([SampleSpec(p, lat, *draw_thresholds(lat.n_beams, p))]), p.dt, "gear5",
                 contacts=False)
    rng = np.random.default_rng(3)
    q = [rng.normal(size=(lat.n_polygons, 3)) * 10.0 ** -k for k in range(6)]
    for f, a in zip(eng.q, q):
        f.from_numpy(a)
    eng.predict()
    free = eng.polygon_free.to_numpy() != 0
    assert 0 < free.sum() < lat.n_polygons
    for k in range(6):
        got = eng.q[k].to_numpy()
        want = sum(math.comb(m, k) * q[m] for m in range(k, 6))
        scale = sum(math.comb(m, k) * np.abs(q[m]) for m in range(k, 6))
        assert np.all(np.abs(got[free] - want[free]) <= 8e-16 * scale[free]), k
        np.testing.assert_array_equal(got[~free], q[k][~free])
