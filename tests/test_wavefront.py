"""The wavefront kernel (Engine._advance_wave, for layers whose fields take 16 times the
team's L2 caches or more): its schedule, element by element, and its runs against the
straightforward step."""

import numpy as np
import pytest

import taichi_shrink as ts
from taichi_shrink import Params
from taichi_shrink.simulation import simulate
from workers import THREADS


#: the layer most runs here compare on (L = 40: enough blocks of 64 polygons for the sweep)
RUN = Params(L=40, until=0.026, strain_rate=2.0, delta=0.5, seed=2)
_straight: dict = {}


def straight(p: Params):
    """The straightforward step's run of ``p`` (``Engine.step`` in the model's order),
    made once in this module: several tests compare their runs with the same one."""
    if p not in _straight:
        _straight[p] = simulate(p, serial=False)
    return _straight[p]


@pytest.fixture(autouse=True)
def _fresh_taichi(ti_f64):
    """A fresh Taichi runtime for every test, as in test_run.py (kernels served by
    Taichi's offline cache instead of compiled anew)."""
    ts.init(arch="cpu", threads=THREADS, precision="f64", force=True)
    yield


@pytest.mark.parametrize("team, L, block, depth",
                         [(1, 40, 64, 4), (1, 40, 64, 8), (2, 40, 64, 8), (2, 40, 8, 16), (2, 64, None, 8)])
def test_wavefront_kernel_agrees_exactly_with_the_straightforward_step(ti_f64, monkeypatch, team, L, block,
                                                                       depth):
    """The wavefront kernel (several steps swept through the layer together, for large
    layers, which the engine stores by levels), here on small layers (blocks of 64
    polygons at L = 40, of 8 for a sweep of 16 steps, and the kernel's own block size
    at L = 64, so that the layer has enough blocks for the sweep), one thread sweeping 4
    or 8 steps and a team of two 8 or 16 (what they sweep with a large or a small L2
    cache), against the
    straightforward step in the model's order: the same broken_at, breaking steps and
    kinetic energies, bit for bit, in f64."""
    from taichi_shrink.engine import Engine
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.simulation import Simulation

    ts.init(arch="cpu", threads=max(THREADS, team), precision="f64")   # restarts only if more threads
    monkeypatch.setattr(engine_module, "WAVE_L2_FACTOR", 0)
    if block is not None:
        monkeypatch.setattr(engine_module, "WAVE_BLOCK", block)
    if depth is not None:
        monkeypatch.setattr(engine_module, "WAVE_DEPTH", depth)
    p = RUN.replace(L=L)
    ref = straight(p)
    assert np.isfinite(ref.broken_at).sum() > 100               # a real crack pattern
    sim = Simulation([p], serial=True, team=team)
    assert sim.engine.wave and sim.engine.team == team
    assert sim.engine.wave_depth == depth and sim.engine.slot_ring.shape[0] == depth
    # stored by levels (engine/order.py), which shortens the lag
    assert sim.engine._order is not None and sim.engine.wave_lag[None] < Engine.wave_plan(sim.model)[0]
    wave = sim.run()[0]
    np.testing.assert_array_equal(wave.broken_at, ref.broken_at)
    np.testing.assert_array_equal(wave.data.beams["broken_step"], ref.data.beams["broken_step"])
    np.testing.assert_array_equal(wave.data.history["kinetic_energy"], ref.data.history["kinetic_energy"])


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


@pytest.mark.parametrize("storage", ["model", "levels"])
@pytest.mark.parametrize("L, batch, size", [(40, 1, 64), (48, 1, 64), (24, 3, 64), (64, 1, None)])
def test_wavefront_schedule_orders_every_shared_polygon(L, batch, size, storage):
    """The wavefront kernel's schedule, element by element, in the model's order and in
    the order by levels the engine stores such layers in, with blocks of 64 polygons and
    of the kernel's own size: two blocks of the sweep that touch a common polygon (a
    polygon of the block, or the far end of one of its beams) never share a sweep
    position, and come in the order of the plain step by step sweep (earlier step first,
    then lower block)."""
    from taichi_shrink.engine import Engine, SampleSpec, assemble
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.engine.order import level_order, reach, storage_model
    from taichi_shrink.lattice import build_lattice, draw_thresholds

    specs = []
    for s in range(batch):
        p = Params(L=L, seed=s)
        lat = build_lattice(p)
        specs.append(SampleSpec(p, lat, *draw_thresholds(lat.n_beams, p)))
    model = assemble(specs)
    if storage == "levels":
        order = level_order(model)
        assert order is not None and reach(model.beam_i, model.beam_j, order) < reach(model.beam_i, model.beam_j)
        model = storage_model(model, order)[0]
    N = model.n_polygons
    bi, bj = np.minimum(model.beam_i, model.beam_j), np.maximum(model.beam_i, model.beam_j)
    first = Engine.first_beams(model)
    for q in range(N):                                   # a polygon's own beams
        assert np.all(bi[first[q]:first[q + 1]] == q)
    size = engine_module.WAVE_BLOCK if size is None else size
    depth = 8                                            # as a team of 2 threads with 2 MiB of L2
    lag = 1 + -(-reach(model.beam_i, model.beam_j) // size)       # Engine.wave_plan's, for this size
    if size == engine_module.WAVE_BLOCK:
        assert lag == Engine.wave_plan(model)[0]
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


def test_storage_by_levels_keeps_every_beam_constant_and_slot():
    """engine/order.py: the order by levels shortens the beams' reach to about one level
    (~L instead of 2L + 1), keeps the samples of a batch together and in order, and the
    stored model keeps every polygon's and beam's constants, each beam's ends i and j,
    and each polygon's slots in the model's order (so every force sum is the same)."""
    from taichi_shrink.engine import SampleSpec, assemble
    from taichi_shrink.engine.order import level_order, reach, storage_model
    from taichi_shrink.lattice import build_lattice, draw_thresholds

    L = 24
    specs = []
    for s in range(2):
        p = Params(L=L, seed=s, delta=0.3)
        lat = build_lattice(p)
        specs.append(SampleSpec(p, lat, *draw_thresholds(lat.n_beams, p)))
    model = assemble(specs)
    order = level_order(model)
    assert sorted(order.tolist()) == list(range(model.n_polygons))
    assert reach(model.beam_i, model.beam_j) == 2 * L + 1
    assert reach(model.beam_i, model.beam_j, order) <= L + L // 2
    stored, beams = storage_model(model, order)
    inv = np.argsort(order)
    off = np.asarray(model.polygon_offset)
    for s in range(model.n_samples):                      # samples together, in order
        assert set(order[off[s]:off[s + 1]].tolist()) == set(range(off[s], off[s + 1]))
    np.testing.assert_array_equal(stored.beam_i, inv[np.asarray(model.beam_i)[beams]])
    np.testing.assert_array_equal(stored.beam_j, inv[np.asarray(model.beam_j)[beams]])
    for name in ("beam_l0", "beam_Db", "beam_d0", "beam_inv_eps_th2", "beam_gap_turn", "beam_sample"):
        np.testing.assert_array_equal(getattr(stored, name), np.asarray(getattr(model, name))[beams])
    for name in ("polygon_mass", "polygon_r0", "polygon_free", "polygon_sample"):
        np.testing.assert_array_equal(getattr(stored, name), np.asarray(getattr(model, name))[order])
    vo, svo = np.asarray(model.polygon_vert_offset), np.asarray(stored.polygon_vert_offset)
    for k in range(0, model.n_polygons, 7):
        q = order[k]
        np.testing.assert_array_equal(stored.polygon_vert_rel[svo[k]:svo[k + 1]],
                                      model.polygon_vert_rel[vo[q]:vo[q + 1]])
    so, sso = np.asarray(model.polygon_beam_offset), np.asarray(stored.polygon_beam_offset)
    for end in ("i", "j"):                                # a beam's slot: same rank in its polygon
        ends = np.asarray(getattr(model, f"beam_{end}"))[beams]
        rank = np.asarray(getattr(model, f"beam_slot_{end}"))[beams] - so[ends]
        np.testing.assert_array_equal(np.asarray(getattr(stored, f"beam_slot_{end}")) - sso[inv[ends]], rank)
    owner = np.minimum(stored.beam_i, stored.beam_j)
    assert np.all(np.diff(owner) >= 0)                    # sorted by owner: Engine.first_beams


def test_wavefront_batch_stored_by_levels_equals_each_sample_alone(ti_f64, monkeypatch):
    """A batch of two samples on the wavefront kernel, stored by levels sample by sample
    (at L = 40 that shortens the lag with blocks of 64 polygons), gives each sample the
    result of its straightforward run alone, bit for bit."""
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.simulation import Simulation

    monkeypatch.setattr(engine_module, "WAVE_L2_FACTOR", 0)
    monkeypatch.setattr(engine_module, "WAVE_BLOCK", 64)
    ps = [RUN.replace(delta=0.0, seed=1), RUN]
    sim = Simulation(ps, serial=True)
    assert sim.engine.wave and sim.engine._order is not None
    batch = sim.run()
    for p, r in zip(ps, batch):
        alone = straight(p)
        assert np.isfinite(alone.broken_at).any()
        np.testing.assert_array_equal(r.broken_at, alone.broken_at)
        np.testing.assert_array_equal(r.data.beams["broken_step"], alone.data.beams["broken_step"])
        np.testing.assert_array_equal(r.data.history["kinetic_energy"], alone.data.history["kinetic_energy"])


def test_checkpoint_of_a_layer_stored_by_levels_is_in_the_models_order(ti_f64, monkeypatch, tmp_path):
    """A run on the wavefront kernel, stored by levels, interrupted and resumed from its
    checkpoint ends bit for bit as the uninterrupted run; the checkpoint holds the state
    in the model's order (the straightforward step's state at its step, element by
    element)."""
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.simulation import Simulation, read_checkpoint

    class Crash:
        def next_strain(self):
            return 0.02

        def update(self, state):
            raise KeyboardInterrupt

        def close(self):
            pass

    monkeypatch.setattr(engine_module, "WAVE_L2_FACTOR", 0)
    monkeypatch.setattr(engine_module, "WAVE_BLOCK", 64)
    p = RUN
    ref = straight(p)
    ck = tmp_path / "run.ckpt"
    sim = Simulation([p], serial=True)
    assert sim.engine._order is not None
    with pytest.raises(KeyboardInterrupt):
        sim.run(checkpoint=ck, checkpoint_every=0.005, observers=[Crash()])
    meta, arrays = read_checkpoint(ck)
    # the straightforward step, in the model's order, to the checkpoint's step
    upto = Simulation([p.replace(until=meta["strain"])], serial=False)
    assert upto.engine._order is None
    upto.run()
    assert upto.n == meta["n"]
    np.testing.assert_array_equal(arrays["q0"], upto.engine.get_q(0))
    np.testing.assert_array_equal(arrays["beam_broken_at"], upto.engine.broken()[0])
    sim2 = Simulation([p], serial=True)
    res = sim2.run(checkpoint=ck, checkpoint_every=0.005, resume=True)[0]
    np.testing.assert_array_equal(res.broken_at, ref.broken_at)
    np.testing.assert_array_equal(res.data.history["kinetic_energy"], ref.data.history["kinetic_energy"])


def test_an_engine_stored_by_levels_reloaded_with_another_layer(ti_f64, monkeypatch):
    """A sweep worker reloads its engine with the next seed's layer (Engine.load): on the
    wavefront kernel the engine orders the new layer by its own levels, and its run equals
    the straightforward run of that layer, bit for bit."""
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.simulation import Simulation

    monkeypatch.setattr(engine_module, "WAVE_L2_FACTOR", 0)
    monkeypatch.setattr(engine_module, "WAVE_BLOCK", 64)
    first, second = RUN.replace(until=0.024, delta=0.3, seed=0), RUN
    a = Simulation(first, serial=True)
    order_a = a.engine._order.copy()
    a.run()
    b = Simulation(second, engine=a.engine)
    assert b.engine is a.engine and b.engine.wave and b.engine._order is not None
    assert not np.array_equal(b.engine._order, order_a)          # the new layer's own levels
    rb = b.run()[0]
    rf = straight(second)
    np.testing.assert_array_equal(rb.broken_at, rf.broken_at)
    np.testing.assert_array_equal(rb.data.beams["broken_step"], rf.data.beams["broken_step"])
    np.testing.assert_array_equal(rb.data.history["kinetic_energy"], rf.data.history["kinetic_energy"])


def test_wavefront_threshold_is_sixteen_l2_caches_per_team_thread(monkeypatch):
    """The wavefront kernel runs where a layer's fields take 16 times the L2 caches of the
    team's cores or more: with 512 KiB per core, from 8 MiB on one thread (an L = 104
    layer, not L = 80) and 16 MiB on two (L = 160); with 2 MiB, 64 MiB on two (L = 256,
    not L = 160); 1 MiB per core where the machine does not say."""
    from types import SimpleNamespace

    import taichi_shrink.runtime as runtime
    from taichi_shrink.engine import Engine
    from taichi_shrink.engine.engine import FIELD_BYTES_PER_POLYGON, wave_min_bytes

    def layer(L):                    # polygons joined in a row: every beam reaches one ahead
        n = L * L
        return SimpleNamespace(n_polygons=n, beam_i=np.arange(n - 1), beam_j=np.arange(1, n))

    monkeypatch.setattr(runtime, "l2_bytes", lambda: 512 * 1024)
    assert (wave_min_bytes(1), wave_min_bytes(2)) == (8 << 20, 16 << 20)
    assert Engine.wave_plan(layer(80), team=1) == (2, False)          # 7.2 MB
    assert Engine.wave_plan(layer(104), team=1) == (2, True)          # 12.2 MB
    assert Engine.wave_plan(layer(104), team=2) == (2, False)
    assert Engine.wave_plan(layer(160), team=2) == (2, True)          # 28.8 MB
    # the engine's own field size decides, where it is given (f32 fields are smaller)
    assert Engine.wave_plan(layer(160), team=2, field_bytes=16 << 20) == (2, True)
    assert Engine.wave_plan(layer(160), team=2, field_bytes=(16 << 20) - 1) == (2, False)
    monkeypatch.setattr(runtime, "l2_bytes", lambda: 2048 * 1024)
    assert Engine.wave_plan(layer(160), team=2) == (2, False)
    assert Engine.wave_plan(layer(256), team=2) == (2, True)          # 73.7 MB >= 64 MiB
    monkeypatch.setattr(runtime, "l2_bytes", lambda: None)
    assert wave_min_bytes(2) == 32 << 20
    assert FIELD_BYTES_PER_POLYGON * 160 * 160 < 32 << 20 <= FIELD_BYTES_PER_POLYGON * 176 * 176


def test_wavefront_depth_is_four_steps_per_thread_and_eight_below_2_mib_of_l2(monkeypatch):
    """The wavefront kernel sweeps four steps per team thread together; where a core's L2
    is below 2 MiB (or not known: 1 MiB assumed), eight; WAVE_DEPTH overrides both."""
    import taichi_shrink.runtime as runtime
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.engine.engine import wave_depth

    monkeypatch.setattr(runtime, "l2_bytes", lambda: 2048 * 1024)
    assert [wave_depth(t) for t in (1, 2, 4)] == [4, 8, 16]
    monkeypatch.setattr(runtime, "l2_bytes", lambda: 2048 * 1024 - 1)
    assert [wave_depth(t) for t in (1, 2, 4)] == [8, 16, 32]
    monkeypatch.setattr(runtime, "l2_bytes", lambda: 512 * 1024)
    assert [wave_depth(t) for t in (1, 2, 4)] == [8, 16, 32]
    monkeypatch.setattr(runtime, "l2_bytes", lambda: None)
    assert wave_depth(1) == 8
    monkeypatch.setattr(engine_module, "WAVE_DEPTH", 4)
    assert wave_depth(1) == wave_depth(2) == 4


def _ring_collision(model, width: int, block: int) -> tuple[int, bool]:
    """One step of the wavefront kernel's slot ring on a layer stored as ``model``, block
    by block as the kernel goes (block c's own beams put their two slots, then block c's
    polygons take theirs): the most slots alive at once, and whether a slot was put where
    another live one was (slot k lives at k % width), or a polygon found another slot's
    value in one of its places."""
    from taichi_shrink.engine import Engine

    first = Engine.first_beams(model)
    off = np.asarray(model.polygon_beam_offset)
    si, sj = np.asarray(model.beam_slot_i), np.asarray(model.beam_slot_j)
    ring, most, clash = {}, 0, False
    for lo in range(0, model.n_polygons, block):
        hi = min(lo + block, model.n_polygons)
        for b in range(first[lo], first[hi]):
            for k in (si[b], sj[b]):
                clash |= ring.get(k % width, k) != k
                ring[k % width] = k
        most = max(most, len(ring))
        for k in range(off[lo], off[hi]):
            clash |= ring.pop(k % width, None) != k
    return most, clash


@pytest.mark.parametrize("L, batch", [(40, 1), (24, 3), (64, 1)])
def test_the_slot_ring_never_puts_two_live_slots_in_one_place(ti_f64, monkeypatch, L, batch):
    """The wavefront kernel keeps each step's slots in a ring of ring_width places (a
    power of two, at least the slots of any lag consecutive blocks): stepped through in
    numpy block by block as the kernel goes, no slot lands on a live one and every
    polygon finds its own; a ring one power of two smaller than the most slots alive at
    once would clash (so the check can fail)."""
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.simulation import Simulation

    monkeypatch.setattr(engine_module, "WAVE_L2_FACTOR", 0)
    monkeypatch.setattr(engine_module, "WAVE_BLOCK", 64)
    sim = Simulation([RUN.replace(L=L, seed=s) for s in range(batch)], serial=True)
    e = sim.engine
    assert e.wave
    model, lag, (rows, width) = e._store, e.wave_lag[None], e.slot_ring.shape
    assert rows == e.wave_depth and width == engine_module.ring_width(model, lag)
    off = np.asarray(model.polygon_beam_offset)
    ends = np.minimum(np.arange(0, model.n_polygons + 64, 64), model.n_polygons)
    span = max(off[ends[min(c + lag, len(ends) - 1)]] - off[ends[c]] for c in range(len(ends)))
    assert width & (width - 1) == 0 and span <= width < 2 * span
    most, clash = _ring_collision(model, width, 64)
    assert not clash and most <= span
    smaller = 1 << ((most - 1).bit_length() - 1)            # below the most alive at once
    assert _ring_collision(model, smaller, 64)[1]


def test_a_layer_too_large_for_the_engines_slot_ring_runs_on_the_team_kernel(ti_f64, monkeypatch):
    """An engine reloaded with a layer whose slots of one lag do not fit its ring (here a
    ring built too small on purpose) steps it on the team kernel, in the model's order,
    with the straightforward step's result bit for bit."""
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.simulation import Simulation

    monkeypatch.setattr(engine_module, "WAVE_L2_FACTOR", 0)
    monkeypatch.setattr(engine_module, "WAVE_BLOCK", 64)
    real = engine_module.ring_width
    monkeypatch.setattr(engine_module, "ring_width", lambda model, lag: 64)
    a = Simulation(RUN, serial=True)
    assert a.engine.wave and a.engine.slot_ring.shape[1] == 64
    monkeypatch.setattr(engine_module, "ring_width", real)
    b = Simulation(RUN, engine=a.engine)
    assert b.engine is a.engine and not b.engine.wave and b.engine._order is None
    rb = b.run()[0]
    rf = straight(RUN)
    np.testing.assert_array_equal(rb.broken_at, rf.broken_at)
    np.testing.assert_array_equal(rb.data.history["kinetic_energy"], rf.data.history["kinetic_energy"])


def test_the_wavefront_kernel_switched_on_without_a_ring_for_it_refuses_to_step(ti_f64):
    """An engine planned for the team kernel has a slot ring of one slot: switching its
    wavefront kernel on by hand (Engine.wave, as a benchmark might) stops with an error
    that says why, before a step, instead of mixing the slots of different polygons."""
    from taichi_shrink.simulation import Simulation

    sim = Simulation(RUN, serial=True)
    e = sim.engine
    assert not e.wave and e.slot_ring.shape == (1, 1)
    q = e.get_q(0).copy()
    e.wave = True
    with pytest.raises(RuntimeError, match="slot ring"):
        e.advance(0, e.wave_depth, 0.0, 1e-3)
    np.testing.assert_array_equal(e.get_q(0), q)        # nothing stepped
    e.wave = False
    e.advance(0, 8, 0.0, 1e-3)                           # the team kernel steps it
    assert not np.array_equal(e.get_q(0), q)
