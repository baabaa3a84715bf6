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
