"""Runs end to end: the run file, determinism, batching, protocols, instability."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

import taichi_shrink as ts
from taichi_shrink import NumericalInstabilityError, Params
from taichi_shrink.simulation import simulate, simulate_batch
from observers import Interrupt
from workers import THREADS

SMALL = dict(L=8, until=0.032, record_every=1e-3, strain_rate=1.0)


@pytest.fixture(autouse=True)
def _fresh_taichi(ti_f64):
    """A fresh Taichi runtime for every test: the kernels of the k-th Simulation of a
    runtime are the same from test to test, so Taichi's offline cache serves them instead
    of compiling every Simulation's anew (a cold-cache suite is dominated by compiling)."""
    ts.init(arch="cpu", threads=THREADS, precision="f64", force=True)
    yield


@pytest.fixture(scope="module")
def run_file(ti_f64, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r.h5"
    res = simulate(Params(**SMALL, delta=0.3, seed=5), out, snapshot_at=[0.01, 0.03])
    return out, res


def test_run_file_layout_readable_with_h5py(run_file):
    out, res = run_file
    with h5py.File(out, "r") as f:
        params = json.loads(f.attrs["params"])
        assert params["delta"] == 0.3 and params["seed"] == 5 and params["L"] == 8
        for key in ("taichi_shrink_version", "taichi_version", "numpy_version"):
            assert params[key]
        n = f["lattice/area"].shape[0]
        b = f["beams/i"].shape[0]
        assert n == 64 and f["lattice/seeds"].shape == (n, 2) and f["lattice/boundary"].dtype == bool
        assert f["beams/j"].shape == (b,) and f["beams/broken_at"].shape == (b,)
        broken_at, step = f["beams/broken_at"][()], f["beams/broken_step"][()]
        assert np.array_equal(np.isfinite(broken_at), step >= 0)
        assert np.isfinite(broken_at).any() and (~np.isfinite(broken_at)).any()
        h = f["history"]
        strain = h["strain"][()]
        assert strain[0] == 0 and abs(strain[-1] - 0.032) < 1e-5 and np.all(np.diff(strain) > 0)
        assert np.all(np.diff(h["broken_fraction"][()]) >= 0)
        # broken fraction in the history agrees with broken_at
        for e, nb in zip(strain, h["broken_fraction"][()]):
            assert nb == pytest.approx((broken_at <= e).sum() / b)
        assert h["kinetic_energy"].shape == strain.shape
        s = f["snapshots"]
        assert s["displacement"].shape == (2, n, 2) and s["beam_strain"].shape == (2, b)
        assert abs(s["strain"][0] - 0.01) < 1e-5
        # no temporary file left beside the run file
    assert [p.name for p in out.parent.iterdir()] == ["r.h5"]


def test_same_seed_same_result_other_seed_differs(ti_f64, run_file):
    _, res = run_file
    again = simulate(Params(**SMALL, delta=0.3, seed=5))
    np.testing.assert_array_equal(res.broken_at, again.broken_at)
    other = simulate(Params(**SMALL, delta=0.3, seed=6))
    assert not np.array_equal(np.isnan(res.broken_at[:50]), np.isnan(other.broken_at[:50])) or \
        not np.allclose(np.nan_to_num(res.broken_at[:50]), np.nan_to_num(other.broken_at[:50]))


def test_layers_of_one_size_share_the_engine_field_shapes(ti_f64, monkeypatch):
    """Seeds of one size differ by a few beams and vertices. The engine allocates its beam
    and vertex arrays at capacity(count), so that their kernels (compiled for the
    fields' shapes) serve every seed instead of being compiled anew for each. The
    padding changes nothing: a run equals, bit for bit, the same run with arrays of
    exactly the counts, and leaves the padded beams untouched."""
    import taichi_shrink.engine.engine as engine
    from taichi_shrink.simulation import Simulation
    n = np.arange(1, 400_000, 997)
    c = np.array([engine.capacity(k) for k in n])
    assert np.all(c >= n) and np.all(np.diff(c) >= 0) and np.all(c <= n * (1 + 1 / 16))
    assert engine.capacity(18882) == engine.capacity(18890)     # the L = 80 seeds' beam counts
    params = [Params(L=20, until=0.03, strain_rate=2.0, delta=0.3, seed=s) for s in (0, 2, 3)]
    sims = [Simulation(p) for p in params]
    assert len({s.model.n_beams for s in sims}) == 3              # the seeds do differ
    shapes = {tuple(f.shape for f in (s.engine.beam_i, s.engine.slot_force, s.engine.polygon_vert_rel))
              for s in sims}
    assert len(shapes) == 1
    padded = sims[1].run()[0]
    e, B = sims[1].engine, sims[1].model.n_beams
    assert e.beam_i.shape[0] > B and np.isfinite(padded.broken_at).sum() > 50
    assert np.all(e.beam_intact.to_numpy()[B:] == 1) and np.all(np.isnan(e.beam_broken_at.to_numpy()[B:]))
    monkeypatch.setattr(engine, "capacity", lambda k: max(int(k), 1))
    exact = Simulation(params[1])
    assert exact.engine.beam_i.shape[0] == B
    res = exact.run()[0]
    np.testing.assert_array_equal(res.broken_at, padded.broken_at)
    np.testing.assert_array_equal(res.data.history["kinetic_energy"], padded.data.history["kinetic_energy"])


def test_an_engine_reloaded_with_another_layer_runs_it_as_a_new_one_would(ti_f64):
    """A sweep worker runs seed after seed on one engine (Engine.load): the second layer's
    run on the first one's engine equals, bit for bit, its run on an engine of its own;
    an engine that does not fit (other shapes, time step, runtime) is refused."""
    from taichi_shrink.engine import Engine
    from taichi_shrink.errors import ParameterError
    from taichi_shrink.simulation import Simulation
    first, second = (Params(L=20, until=0.03, strain_rate=2.0, delta=0.3, seed=s) for s in (0, 2))
    a = Simulation(first)
    ra = a.run()[0]
    assert np.isfinite(ra.broken_at).sum() > 50         # the engine is left broken and moving
    b = Simulation(second, engine=a.engine)
    assert b.engine is a.engine and b.model.n_beams != a.model.n_beams
    assert b.engine.model is b.model and b.engine.n_beams == b.model.n_beams
    rb = b.run()[0]
    fresh = Simulation(second)
    assert fresh.engine is not a.engine
    rf = fresh.run()[0]
    np.testing.assert_array_equal(rb.broken_at, rf.broken_at)
    np.testing.assert_array_equal(rb.data.beams["broken_step"], rf.data.beams["broken_step"])
    for key in ("kinetic_energy", "broken"):
        np.testing.assert_array_equal(rb.data.history[key], rf.data.history[key])
    with pytest.raises(ParameterError, match="does not fit"):
        Simulation(Params(L=16, seed=0), engine=a.engine)
    with pytest.raises(ParameterError, match="does not fit"):
        Simulation(Params(L=20, seed=2, dt=second.dt / 2), engine=a.engine)
    with pytest.raises(ValueError, match="does not fit"):
        a.engine.load(Simulation(Params(L=16, seed=0)).model)
    counts = Engine.counts(b.model)
    assert Engine.counts_of(b.lattices) == counts              # the batch's counts before assembling it
    assert a.engine.fits(counts, second.dt, second.integrator, second.tension_only, second.contacts)
    ts.init(arch="cpu", threads=THREADS, precision="f64", force=True)   # drops the engine's fields
    assert not a.engine.fits(counts, second.dt, second.integrator, second.tension_only, second.contacts)


def test_simulate_runs_on_the_engine_of_an_earlier_call_that_fits(ti_f64):
    """simulate() reuses the engine of an earlier call where the batch fits (same field
    shapes, numerics and Taichi runtime), with the result a new engine gives; another
    time step gets an engine of its own, and a restarted runtime forgets them all."""
    from taichi_shrink import simulation as simulation_module
    from taichi_shrink.simulation import Simulation
    engines = simulation_module._ENGINES
    first, second = (Params(L=12, until=0.03, strain_rate=2.0, delta=0.3, seed=s) for s in (0, 2))
    simulate(first)
    engine = engines[0]
    reused = simulate(second)
    assert engines[0] is engine                                   # second fits the first's engine
    fresh = Simulation(second)
    assert fresh.engine is not engine
    rf = fresh.run()[0]
    assert np.isfinite(rf.broken_at).sum() > 20                   # the first run left it cracked
    np.testing.assert_array_equal(reused.broken_at, rf.broken_at)
    np.testing.assert_array_equal(reused.data.beams["broken_step"], rf.data.beams["broken_step"])
    np.testing.assert_array_equal(reused.data.history["kinetic_energy"], rf.data.history["kinetic_energy"])
    simulate(Params(L=12, until=0.002, strain_rate=2.0, seed=0, dt=first.dt / 2))
    assert engines[0] is not engine and engines[1] is engine     # another time step: another engine
    simulate(first)
    assert engines[0] is engine and len(engines) == 2
    ts.init(arch="cpu", threads=THREADS, precision="f64", force=True)
    simulate(first)
    assert engine not in engines and len(engines) == 1


def test_the_sampled_state_is_the_reference_kinematics(ti_f64):
    """What observers (movie frames) and snapshots get, for the second sample of a batch:
    the positions, and per beam eps_b = (ell - l) / l and max |Theta| of the numpy
    reference at the current positions, NaN for the broken beams."""
    import reference as ref
    from taichi_shrink.simulation import Simulation
    ps = [Params(L=10, until=0.03, strain_rate=2.0, delta=0.3, seed=s) for s in (4, 5)]
    sim = Simulation(ps)
    sim.run(until=0.025)
    st = sim.sample_state(1)
    m, spec = sim.model, sim.specs[1]
    a, b = m.polygon_offset[1], m.polygon_offset[2]
    c, d = m.beam_offset[1], m.beam_offset[2]
    q = sim.engine.get_q(0)[a:b]
    np.testing.assert_array_equal(st.displacement, q[:, :2])
    np.testing.assert_array_equal(st.rotation, q[:, 2])
    broken = np.isfinite(sim.engine.broken()[0][c:d])
    assert 0 < broken.sum() < len(broken)
    np.testing.assert_array_equal(st.broken, broken)
    assert st.broken_fraction == broken.mean() and st.strain == sim.strain
    k = ref.beam_kinematics(ref.RefLayer.from_lattice(spec.lattice, ps[1], spec.eps_th, spec.theta_th), q, sim.strain)
    eps_b = (k["ell"] - k["l"]) / k["l"]
    theta = np.maximum(np.abs(k["theta_i"]), np.abs(k["theta_j"]))
    assert np.all(np.isnan(st.beam_strain[broken])) and np.all(np.isnan(st.beam_theta[broken]))
    np.testing.assert_allclose(st.beam_strain[~broken], eps_b[~broken], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st.beam_theta[~broken], theta[~broken], rtol=1e-12, atol=1e-15)


def test_batch_equals_each_sample_alone(ti_f64):
    ps = [Params(**SMALL, delta=d, seed=s) for d, s in ((0.0, 1), (0.5, 2), (0.9, 3))]
    batch = simulate_batch(ps, serial=True)
    for p, r in zip(ps, batch):
        alone = simulate(p, serial=True)
        np.testing.assert_array_equal(r.broken_at, alone.broken_at)
        np.testing.assert_array_equal(r.data.history["kinetic_energy"], alone.data.history["kinetic_energy"])


def test_team_kernel_agrees_exactly_with_the_straightforward_step(ti_f64):
    """The optimised step (team kernel: merged passes, 1 or 2 threads spinning at a
    barrier) against the straightforward one (Engine.step: six named kernels, one launch
    each), over a whole run with cracking: the same broken_at and breaking steps, bit
    for bit, in f64."""
    ts.init(arch="cpu", threads=2, precision="f64", force=True)   # a team of 2 whatever THREADS is
    p = Params(L=8, until=0.026, strain_rate=2.0, delta=0.5, seed=2)
    straight = simulate(p, serial=False)
    assert np.isfinite(straight.broken_at).sum() > 20           # a real crack pattern
    for team in (1, 2):
        opt = simulate(p, serial=True, team=team)
        np.testing.assert_array_equal(opt.broken_at, straight.broken_at)
        np.testing.assert_array_equal(opt.data.beams["broken_step"], straight.data.beams["broken_step"])
        np.testing.assert_array_equal(opt.data.history["kinetic_energy"],
                                      straight.data.history["kinetic_energy"])


@pytest.mark.parametrize("tension_only", [True, False])
def test_skipped_breaking_checks_break_the_same_beams_under_a_sudden_strain(ti_f64, tension_only):
    """The one-launch kernels judge a beam only once it has travelled past its allowance
    (Engine.beam_step, physics.check_allowance). Under a sudden strain of 0.8 eps_th
    (waves run through the layer and beams break for hundreds of steps, the bench's
    state) the team kernel, with its checks skipped, with every check evaluated
    (exact_criterion) and the straightforward step break the same beams at the same
    steps, bit for bit, in f64, with and without tension_only; and most checks were
    skipped (most intact beams have an allowance left at the end)."""
    from taichi_shrink.simulation import Simulation
    ts.init(arch="cpu", threads=2, precision="f64", force=True)
    p = Params(L=12, delta=0.6, seed=5, tension_only=tension_only)
    eps = 0.8 * p.eps_th
    runs = {}
    for name, serial, exact in (("straight", False, False), ("skipped", True, False), ("exact", True, True)):
        e = Simulation([p], serial=serial, team=2).engine
        e.exact_criterion = exact
        for k in range(4):
            e.advance(150 * k, 150, 0.0, eps)
        runs[name] = e.broken()
        if name == "skipped":
            intact = np.asarray(e.beam_intact.to_numpy()[:e.n_beams], bool)
            limits = e.beam_check_limit.to_numpy()[:e.n_beams]
            assert (limits[intact] > -1e300).mean() > 0.5
    at, step = runs["straight"]
    assert 20 < (step >= 0).sum() < 0.9 * len(step) and len(np.unique(step[step >= 0])) > 10
    for name in ("skipped", "exact"):
        np.testing.assert_array_equal(runs[name][0], at)
        np.testing.assert_array_equal(runs[name][1], step)


_F32_SCRIPT = """
import json, numpy as np, taichi_shrink as ts
ts.init(precision="f32", threads=2)
p = ts.Params(L=8, until=0.026, strain_rate=2.0, delta=0.5, seed=2, precision="f32")
a = ts.simulate(p, serial=True, team=2)
b = ts.simulate(p, serial=False)
print(json.dumps({"same": bool(np.array_equal(a.broken_at, b.broken_at, equal_nan=True)),
                  "onset": a.onset_strain, "fraction": float(np.isfinite(a.broken_at).mean())}))
"""


def test_team_kernel_in_f32_within_tolerance_of_f64(ti_f64):
    """In f32 the optimised and the straightforward step still agree bit for bit (same
    functions, same order); against f64 the run agrees within the stated tolerance: onset
    strain within 0.1 % and broken fraction within 0.02."""
    import json
    out = subprocess.run([sys.executable, "-c", _F32_SCRIPT], check=True, capture_output=True, text=True).stdout
    f32 = json.loads(out.strip().splitlines()[-1])
    assert f32["same"]
    f64 = simulate(Params(L=8, until=0.026, strain_rate=2.0, delta=0.5, seed=2), serial=True)
    assert f32["onset"] == pytest.approx(f64.onset_strain, rel=1e-3)
    assert abs(f32["fraction"] - float(np.isfinite(f64.broken_at).mean())) <= 0.02


_SCRIPT = """
import sys, taichi_shrink as ts
ts.init(threads=int(sys.argv[1]))
ts.simulate(ts.Params(L=8, until=0.026, strain_rate=2.0, delta=0.4, seed=3), sys.argv[2],
            serial=sys.argv[3] == "serial")
"""


@pytest.mark.parametrize("mode", ["serial", "parallel"])
def test_bit_identical_run_file_on_1_and_2_threads(tmp_path, mode):
    files = []
    for threads in (1, 2):
        out = tmp_path / f"t{threads}.h5"
        subprocess.run([sys.executable, "-c", _SCRIPT, str(threads), str(out), mode], check=True,
                       capture_output=True)
        files.append(out.read_bytes())
    assert files[0] == files[1]


def test_instability_stops_with_a_clear_error(ti_f64, tmp_path):
    out = tmp_path / "blow.h5"
    with pytest.raises(NumericalInstabilityError) as exc:
        simulate(Params(L=6, until=0.01, dt=2e-4), out)
    msg = str(exc.value)
    assert "instability" in msg and "dt" in msg and "zeta" in msg
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_verlet_and_relax_agree_with_gear_rate(ti_f64):
    base = dict(L=8, until=0.026, delta=0.0, seed=4)
    gear = simulate(Params(**base, strain_rate=0.5))
    verlet = simulate(Params(**base, strain_rate=0.5, integrator="verlet"))
    relax = simulate(Params(**base, protocol="relax", relax_step=1e-4))
    assert np.isfinite(gear.onset_strain)
    assert verlet.onset_strain == pytest.approx(gear.onset_strain, rel=2e-3)
    # the relax protocol resolves the onset to one strain increment
    assert abs(relax.onset_strain - gear.onset_strain) <= 1.5e-4
    assert relax.data.history["kinetic_energy"][-1] < gear.data.history["kinetic_energy"][-1] * 10


def test_f32_run_close_to_f64(ti_f64):
    code = ("import taichi_shrink as ts; ts.init(precision='f32');"
            "r = ts.simulate(ts.Params(L=8, until=0.026, seed=4, precision='f32')); print(repr(r.onset_strain))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    f32 = float(out.strip().splitlines()[-1])
    f64 = simulate(Params(L=8, until=0.026, seed=4)).onset_strain
    assert f32 == pytest.approx(f64, rel=1e-3)


def test_no_taichi_init_at_import():
    code = "import taichi_shrink, taichi_shrink.simulation, taichi_shrink.engine; import taichi_shrink.runtime as r; print(r.current())"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip().splitlines()[-1] == "None"


def test_more_threads_than_cores_warns_and_gives_the_same_result(tmp_path, caplog):
    from taichi_shrink.runtime import cores
    p = Params(L=4, until=0.04, strain_rate=20.0, record_every=1e-3)
    ts.init(arch="cpu", threads=1, precision="f64", force=True)
    a = simulate(p, tmp_path / "a.h5")
    with caplog.at_level("WARNING", logger="taichi_shrink.runtime"):
        ts.init(arch="cpu", threads=cores() + 1, precision="f64", force=True)
    assert f"'threads' = {cores() + 1} is more than the {cores()} cores" in caplog.text
    b = simulate(p, tmp_path / "b.h5")
    assert np.isfinite(a.broken_at).any() and np.array_equal(a.broken_at, b.broken_at, equal_nan=True)
    with caplog.at_level("WARNING", logger="taichi_shrink.runtime"):
        caplog.clear()
        ts.init(arch="cpu", threads=cores(), precision="f64", force=True)
    assert "more than" not in caplog.text
    for bad in ("2", 1.5, True, -1):
        with pytest.raises(ts.errors.ParameterError, match="'threads'"):
            ts.init(arch="cpu", threads=bad, precision="f64", force=True)


@pytest.mark.parametrize("protocol", ["rate", "relax"])
def test_checkpoint_resume_is_bit_identical(ti_f64, tmp_path, protocol):
    p = Params(L=8, until=0.03, delta=0.5, seed=9, protocol=protocol, relax_step=5e-4, strain_rate=1.0)
    ref = simulate(p)
    ck = tmp_path / "run.ckpt"
    with pytest.raises(KeyboardInterrupt):
        simulate(p, checkpoint=ck, checkpoint_every=0.004, observers=[Interrupt(0.021)])
    assert ck.exists()
    res = simulate(p, tmp_path / "r.h5", checkpoint=ck, checkpoint_every=0.004, resume=True)
    np.testing.assert_array_equal(res.broken_at, ref.broken_at)
    for k in ("strain", "broken", "kinetic_energy"):
        np.testing.assert_array_equal(res.data.history[k], ref.data.history[k])
    assert not ck.exists()
    # a checkpoint of other parameters is refused
    with pytest.raises(KeyboardInterrupt):
        simulate(p, checkpoint=ck, checkpoint_every=0.004, observers=[Interrupt(0.021)])
    with pytest.raises(ts.InputFileError, match="other parameters"):
        simulate(p.replace(seed=10), checkpoint=ck, resume=True)


@pytest.mark.parametrize("delta", [0.0, 0.6])
def test_doubled_time_step_moves_the_breaks_by_a_few_steps(ti_f64, delta):
    """The paper recipe's dt = 4e-6 s (render/paper.toml) against the default 2e-6 s: as
    many beams break (to 2 %), the onset is the same to one step, and the k-th break of one
    run lies within a strain of 2e-5 (10 steps at 2e-6 s) of the other's k-th for 90 % of the
    breaks (measured on seeds 0-5: 95 % within 1.4e-5 but for one seed at delta = 0.6,
    whose later breaks drift by up to 4.5e-4; at L = 12 some runs branch further, which
    the L = 40 and L = 80 studies in the README show is statistically invisible)."""
    shifts, ends = [], []
    for seed in range(3):
        base = dict(L=10, until=0.04, delta=delta, seed=seed)
        a = simulate(Params(**base, dt=2e-6))
        b = simulate(Params(**base, dt=4e-6))
        step_b = Params().strain_rate * 4e-6                  # strain per step of run b
        assert abs(b.onset_strain - a.onset_strain) <= step_b + 1e-12
        sa = np.sort(a.broken_at[np.isfinite(a.broken_at)])
        sb = np.sort(b.broken_at[np.isfinite(b.broken_at)])
        ends.append((sa.size, sb.size))
        n = min(sa.size, sb.size)
        shifts.append(np.abs(sa[:n] - sb[:n]))
    shifts = np.concatenate(shifts)
    for na, nb in ends:
        assert abs(na - nb) <= 0.02 * na, ends
    assert np.mean(shifts <= 2e-5) >= 0.9, np.quantile(shifts, [0.5, 0.9, 1.0])


@pytest.mark.parametrize("delta", [0.0, 0.6])
def test_fast_forwarded_elastic_stage_leaves_the_cracks_unchanged(ti_f64, delta):
    base = dict(L=10, until=0.03, delta=delta, seed=2, strain_rate=1.0)
    slow = simulate(Params(**base, elastic_speedup=1.0))
    fast = simulate(Params(**base, elastic_speedup=10.0))
    assert fast.steps < slow.steps
    assert fast.onset_strain == pytest.approx(slow.onset_strain, rel=1e-4)
    grid = np.linspace(0, 0.03, 31)
    nb_slow = [(slow.broken_at <= e).mean() for e in grid]
    nb_fast = [(fast.broken_at <= e).mean() for e in grid]
    np.testing.assert_allclose(nb_fast, nb_slow, atol=0.01)


def test_the_fast_forward_ends_at_the_same_step_with_checks_skipped(ti_f64):
    """During the fast-forwarded elastic stage the one-launch kernels skip only beams whose
    criterion surely stays below elastic_below (Engine.surely_below), so the stage ends at
    the chunk where the largest criterion reaches it, as with every check evaluated
    (Engine.exact_criterion): the same run, bit for bit (breaks, breaking steps, the
    recorded history), on a fast-forward that ends before the first break."""
    from taichi_shrink.simulation import Simulation
    p = Params(L=10, until=0.03, delta=0.6, seed=2, strain_rate=1.0, elastic_speedup=10.0, elastic_below=0.3)
    runs = []
    for exact in (False, True):
        sim = Simulation([p], serial=True)
        sim.engine.exact_criterion = exact
        runs.append(sim.run()[0])
    slow = simulate(p.replace(elastic_speedup=1.0), serial=True)
    assert runs[0].steps < slow.steps                       # the stage was fast-forwarded
    for name in ("broken_step",):
        np.testing.assert_array_equal(runs[0].data.beams[name], runs[1].data.beams[name])
    np.testing.assert_array_equal(runs[0].broken_at, runs[1].broken_at)
    assert runs[0].steps == runs[1].steps
    for key in runs[1].data.history:
        np.testing.assert_array_equal(runs[0].data.history[key], runs[1].data.history[key])


def test_cache_sizes_as_sysfs_writes_them():
    from taichi_shrink.runtime import _kib, caches, l2_bytes
    assert [_kib(s) for s in ("32K", "512K", "32768K", "2M", "1G", "65536")] == \
        [32, 512, 32768, 2048, 1 << 20, 64]
    l2 = [c for c in caches() if c["level"] == 2]
    assert l2_bytes() == (1024 * l2[0]["size_kib"] if l2 else None)


def test_the_offline_cache_may_hold_every_kernel_the_package_compiles(ti_f64):
    """Taichi's offline cache is allowed 1 GiB, not its default 100 MiB, past which it
    deletes the least recently used quarter of the compiled kernels (which then compile
    again in every run)."""
    import taichi as ti

    from taichi_shrink.runtime import OFFLINE_CACHE_BYTES
    cfg = ti.lang.impl.current_cfg()
    assert cfg.offline_cache and cfg.offline_cache_max_size_of_files == OFFLINE_CACHE_BYTES == 1 << 30
