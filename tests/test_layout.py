"""Where the engine's fields lie in memory (engine/layout.py): every array at its own cache
set, the layout as Taichi made it, and the same results as with the arrays back to back."""

import numpy as np
import pytest

from taichi_shrink import Params
from taichi_shrink.engine.layout import LINE, PAGE, field_offsets


def _engines(L):
    from taichi_shrink.engine import Engine
    from taichi_shrink.simulation import Simulation
    p = Params(L=L, seed=3)
    sim = Simulation([p])
    packed = Engine(sim.model, p.dt, p.integrator, p.tension_only, p.contacts, stagger=False)
    return p, sim.engine, packed


@pytest.mark.parametrize("L", [16, 32])
def test_every_array_of_the_engine_starts_at_its_own_cache_set(ti_f64, L):
    """L = 32: 1,024 polygons, so every polygon array of 8, 16 or 24-byte elements is a
    multiple of 4 KiB long, and back to back their element i would share a cache set."""
    _, staggered, packed = _engines(L)
    for engine in (staggered, packed):
        lay = engine.layout
        # the layout the engine computed is the one Taichi made
        assert field_offsets(lay.fields) == lay.starts
        assert len(lay.fields) >= 40
    starts = np.array(staggered.layout.starts)
    slots = (starts % PAGE) // LINE
    assert np.all(starts % LINE == 0)
    assert len(set(slots.tolist())) == len(slots)                  # no two arrays share a set
    assert np.all(np.diff(starts) > 0)
    lay = packed.layout
    ends = np.array([s + size * int(np.prod(f.shape)) for s, size, f in zip(lay.starts, lay.element_sizes, lay.fields)])
    gaps = np.array(lay.starts[1:]) - ends[:-1]
    assert np.all(gaps >= 0) and np.all(gaps <= 16)                # back to back (0-d fields between)
    assert packed.layout.pad_bytes == 0
    assert 0 < staggered.layout.pad_bytes < len(starts) * PAGE
    if L == 32:
        # what the staggering avoids: back to back, same-size arrays start at the same set
        ps = np.array(packed.layout.starts)
        sizes = np.array(packed.layout.element_sizes)
        same = [(ps[sizes == s] % PAGE).tolist() for s in (8, 24)]
        assert any(len(x) - len(set(x)) > 0 for x in same)


def test_staggered_and_packed_fields_give_the_same_run_bit_for_bit(ti_f64):
    p, a, b = _engines(24)
    eps = 0.8 * p.eps_th
    for e in (a, b):
        e.advance(0, 600, 0.0, eps)
    assert np.isfinite(a.broken()[0]).sum() > 10                   # beams broke
    np.testing.assert_array_equal(a.get_q(0), b.get_q(0))
    for x, y in zip(a.broken(), b.broken()):
        np.testing.assert_array_equal(x, y)
