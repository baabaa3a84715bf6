"""The wavefront kernel (Engine._advance_wave, layers of 65,536 polygons or more): its
schedule, element by element, and its runs against the straightforward step."""

import numpy as np
import pytest

import taichi_shrink as ts
from taichi_shrink import Params
from taichi_shrink.simulation import simulate
from workers import THREADS


@pytest.fixture(autouse=True)
def _fresh_taichi(ti_f64):
    """A fresh Taichi runtime for every test, as in test_run.py (kernels served by
    Taichi's offline cache instead of compiled anew)."""
    ts.init(arch="cpu", threads=THREADS, precision="f64", force=True)
    yield


@pytest.mark.parametrize("team", [1, 2])
def test_wavefront_kernel_agrees_exactly_with_the_straightforward_step(ti_f64, monkeypatch, team):
    """The wavefront kernel (several steps swept through the layer together, for large
    layers), here on an L = 40 layer, against the straightforward step: the same
    broken_at, breaking steps and kinetic energies, bit for bit, in f64."""
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.simulation import Simulation

    ts.init(arch="cpu", threads=max(THREADS, team), precision="f64")   # restarts only if more threads
    monkeypatch.setattr(engine_module, "WAVE_MIN_POLYGONS", 0)
    p = Params(L=40, until=0.026, strain_rate=2.0, delta=0.5, seed=2)
    straight = simulate(p, serial=False)
    assert np.isfinite(straight.broken_at).sum() > 100          # a real crack pattern
    sim = Simulation([p], serial=True, team=team)
    assert sim.engine.wave and sim.engine.team == team
    wave = sim.run()[0]
    np.testing.assert_array_equal(wave.broken_at, straight.broken_at)
    np.testing.assert_array_equal(wave.data.beams["broken_step"], straight.data.beams["broken_step"])
    np.testing.assert_array_equal(wave.data.history["kinetic_energy"], straight.data.history["kinetic_energy"])


def _wave_units(blocks: int, lag: int, depth: int, count: int):
    """(position, step m, block c) of every block the wavefront kernel works on in a
    chunk of ``count`` steps, as its loop finds them: at each sweep position, for each
    s < depth, step m = k depth + s at block c, where position - s lag = k blocks + c."""
    last = count - 1
    end = blocks + (last % depth) * lag + (last // depth) * blocks
    units = []
    for pos in range(end):
        for s in range(depth):
            if pos >= s * lag:
                m = ((pos - s * lag) // blocks) * depth + s
                if m < count:
                    units.append((pos, m, (pos - s * lag) % blocks))
    return units


@pytest.mark.parametrize("L, batch", [(40, 1), (48, 1), (24, 3)])
def test_wavefront_schedule_orders_every_shared_polygon(L, batch):
    """The wavefront kernel's schedule, element by element: two blocks of the sweep
    that touch a common polygon (a polygon of the block, or the far end of one of its
    beams) never share a sweep position, and come in the order of the plain step by step
    sweep (earlier step first, then lower block)."""
    from taichi_shrink.engine import Engine, SampleSpec, assemble
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.lattice import build_lattice, draw_thresholds

    specs = []
    for s in range(batch):
        p = Params(L=L, seed=s)
        lat = build_lattice(p)
        specs.append(SampleSpec(p, lat, *draw_thresholds(lat.n_beams, p)))
    model = assemble(specs)
    N, bi, bj = model.n_polygons, np.asarray(model.beam_i), np.asarray(model.beam_j)
    first = Engine.first_beams(model)
    for q in range(N):                                   # a polygon's own beams
        assert np.all(bi[first[q]:first[q + 1]] == q)
    lag, _ = Engine.wave_plan(model)
    size, depth = engine_module.WAVE_BLOCK, engine_module.WAVE_DEPTH
    blocks = -(-N // size)
    assert blocks >= depth * lag
    touched = []
    for c in range(blocks):
        lo, hi = c * size, min((c + 1) * size, N)
        touched.append(set(range(lo, hi)) | set(bj[first[lo]:first[hi]].tolist()))
    count = 3 * depth + 1
    units = _wave_units(blocks, lag, depth, count)
    where = {(m, c): pos for pos, m, c in units}
    assert len(where) == len(units)                     # every block of every step, once
    assert set(where) == {(m, c) for m in range(count) for c in range(blocks)}
    for (m1, c1), pos1 in where.items():
        for (m2, c2), pos2 in where.items():
            if (m1, c1) < (m2, c2) and touched[c1] & touched[c2]:
                assert pos1 < pos2, (m1, c1, m2, c2)
