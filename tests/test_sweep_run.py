"""``taichi-shrink sweep`` end to end on a tiny layer: files, resume, SIGKILL, claims, Dask,
and its one-line errors.

One reference sweep (3 δ × 3 samples, L = 6, until 0.03) is run once per module; the
other tests copy it or compare against it.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from taichi_shrink.errors import ParameterError
from taichi_shrink.runfile import read_run
from taichi_shrink.sweep import MANIFEST, read_manifest
from taichi_shrink.sweep.runner import CLAIMS, CHECKPOINTS

from processes import terminate_when

DEFINITION = ["--L", "6", "--delta", "0,0.5,1", "--samples", "3", "--until", "0.03", "--strain-rate", "2"]
NAMES = [f"delta={d}_s{s:03d}.h5" for d in ("0.000", "0.500", "1.000") for s in range(3)]
ENV = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}


def cli(*argv: str) -> int:
    """The ``taichi-shrink`` command (its ``sweep`` subcommand once wired, else the sweep
    package's own entry point, which builds the same options)."""
    try:
        from taichi_shrink.cli import build_parser, main
        sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
        if "sweep" in sub.choices:
            return main(list(argv))
    except (ImportError, StopIteration):
        pass
    from taichi_shrink.sweep.cli import main
    return main(list(argv))


def sweep(out: Path, *extra: str) -> int:
    return cli("sweep", *DEFINITION, *extra, "--out", str(out), "-q")


def state(d: Path) -> dict[str, tuple[int, int]]:
    """(inode, mtime_ns) of every run file: changes when a file is (re)written."""
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in d.glob("*.h5")}


def same_run_files(a: Path, b: Path) -> None:
    """Every dataset and the parameters of two run files are identical."""
    with h5py.File(a) as fa, h5py.File(b) as fb:
        assert json.loads(fa.attrs["params"]) == json.loads(fb.attrs["params"])
        for k in ("final_strain", "steps", "complete"):
            assert fa.attrs[k] == fb.attrs[k]
        names = []
        fa.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        other = []
        fb.visititems(lambda n, o: other.append(n) if isinstance(o, h5py.Dataset) else None)
        assert sorted(names) == sorted(other)
        for n in names:
            x, y = fa[n][()], fb[n][()]
            assert x.dtype == y.dtype and x.shape == y.shape, n
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{a.name}: {n} differs"


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("reference") / "sweep"
    assert sweep(d, "--workers", "2", "--batch", "3") == 0
    return d


@pytest.fixture
def caplog_info(caplog):
    caplog.set_level(logging.INFO, logger="taichi_shrink")
    return caplog


def test_nine_valid_runs_with_distinct_delta_and_seed(reference):
    assert sorted(p.name for p in reference.glob("*.h5")) == NAMES
    man = read_manifest(reference)
    assert man["definition"]["axes"] == {"delta": [0.0, 0.5, 1.0]} and man["definition"]["samples"] == 3
    pairs = set()
    for entry in man["runs"]:
        data = read_run(reference / entry["file"], snapshots=False)
        assert data.attrs["complete"] and data.final_strain >= 0.03
        assert data.params["L"] == 6 and data.params["until"] == 0.03 and data.params["strain_rate"] == 2.0
        assert data.params["seed"] == entry["seed"] and data.params["delta"] == entry["point"]["delta"]
        pairs.add((data.params["delta"], data.params["seed"]))
    assert len(pairs) == 9
    assert len({s for _, s in pairs}) == 9
    broken = [np.isfinite(read_run(reference / n, snapshots=False).broken_at).sum() for n in NAMES]
    assert sum(broken) > 0                 # something happens, so comparisons below mean something
    assert not (reference / CLAIMS).exists() and not (reference / CHECKPOINTS).exists()
    assert not list(reference.glob("*.tmp"))


def test_every_run_repeats_exactly(reference, ti_f64, tmp_path):
    """With batches of one every run is its ``taichi-shrink run`` command; a run of a
    batch-dependent sweep (elastic_speedup > 1) is ``simulate_batch`` of its batch."""
    from taichi_shrink import Params
    from taichi_shrink.cli import main
    from taichi_shrink.simulation import simulate_batch
    man = read_manifest(reference)
    assert man["batches"] == [NAMES[0:3], NAMES[3:6], NAMES[6:9]]
    if man["batch_dependent"]:
        batch = man["batches"][1]
        entries = {e["file"]: e for e in man["runs"]}
        base = man["definition"]["base"]
        params = [Params(**base, delta=entries[n]["point"]["delta"], seed=entries[n]["seed"]) for n in batch]
        for n, r in zip(batch, simulate_batch(params)):
            assert np.array_equal(r.broken_at, read_run(reference / n, snapshots=False).broken_at, equal_nan=True)
    d = tmp_path / "alone"
    assert cli("sweep", "--L", "6", "--delta", "0.5", "--samples", "2", "--until", "0.03", "--strain-rate", "2",
               "--batch", "1", "--workers", "1", "--out", str(d), "-q") == 0
    entry = read_manifest(d)["runs"][1]
    assert read_manifest(d)["batch_dependent"] is False
    args = shlex.split(entry["command"])
    assert args[:2] == ["taichi-shrink", "run"]
    args = args[2:]
    args[args.index("--out") + 1] = str(tmp_path / "alone.h5")
    assert main(["run", *args, "-q"]) == 0
    a = read_run(tmp_path / "alone.h5", snapshots=False)
    b = read_run(d / entry["file"], snapshots=False)
    assert np.isfinite(b.broken_at).any()
    assert np.array_equal(a.broken_at, b.broken_at, equal_nan=True)
    assert np.array_equal(a.history["broken"], b.history["broken"])


def test_second_invocation_does_nothing_then_one_deleted_file_is_redone(reference, tmp_path, caplog_info):
    d = tmp_path / "sweep"
    shutil.copytree(reference, d)
    before = state(d)
    assert sweep(d, "--workers", "2") == 0
    assert state(d) == before
    assert "nothing to do, all 9 runs are complete" in caplog_info.text
    caplog_info.clear()
    victim = NAMES[4]
    (d / victim).unlink()
    assert sweep(d, "--workers", "2") == 0
    after = state(d)
    assert sorted(after) == NAMES
    changed = [n for n in NAMES if after[n] != before[n]]
    assert changed == [victim]
    same_run_files(d / victim, reference / victim)
    assert "1 done, 8 skipped" in caplog_info.text


def test_sigkill_midway_then_resume_gives_every_run_once(reference, tmp_path, caplog_info):
    d = tmp_path / "sweep"
    opts = ["--workers", "1", "--batch", "3", "--checkpoint-every", "0.004"]
    cmd = [sys.executable, "-m", "taichi_shrink.sweep.cli", "sweep", *DEFINITION, *opts, "--out", str(d), "-q"]
    proc = subprocess.Popen(cmd, env=ENV, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    t0 = time.monotonic()
    try:
        # kill once the first batch is written and the second has saved a checkpoint
        while len(list(d.glob("*.h5"))) < 3 or not list((d / CHECKPOINTS).glob("*.npz")):
            assert proc.poll() is None, f"the sweep ended early: {proc.stderr.read().decode()}"
            assert time.monotonic() - t0 < 120, "the sweep wrote no files in 120 s"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    survivors = state(d)
    assert 3 <= len(survivors) < 9, "the sweep finished before it could be killed"
    for name in survivors:                       # whatever counts as done is whole
        read_run(d / name, snapshots=False)
    assert list((d / CLAIMS).glob("*.claim")), "the killed sweep held a claim on its run in flight"

    assert sweep(d, *opts) == 0
    after = state(d)
    assert sorted(after) == NAMES                    # each run once, one file each
    assert all(after[n] == survivors[n] for n in survivors)   # finished runs were not redone
    assert f"{9 - len(survivors)} done, {len(survivors)} skipped" in caplog_info.text
    assert "stale claim" in caplog_info.text
    assert "continued from its checkpoint" in caplog_info.text
    for n in NAMES:
        same_run_files(d / n, reference / n)
    assert not list(d.glob("*.tmp")) and not (d / CLAIMS).exists()


def test_sigterm_ends_a_sweep_as_ctrl_c_does_and_it_resumes(reference, tmp_path, caplog_info):
    """SIGTERM to the sweep (a batch system's time limit): exit status 143 and one line
    saying how to resume; its workers stopped with it, every file it leaves whole, and the
    same command again gives every run once, the reference's."""
    d = tmp_path / "sweep"
    opts = ["--workers", "1", "--batch", "1"]
    status, err = terminate_when(["sweep", *DEFINITION, *opts, "--out", d, "-q"],
                                 lambda: len(list(d.glob("*.h5"))) >= 2, "two run files")
    assert status == 143, err
    assert err.strip().splitlines()[-1] == "taichi-shrink: terminated; the finished runs are kept; repeat the " \
                                           "command to resume (runs in flight are lost)", err
    assert "Traceback" not in err
    survivors = state(d)
    assert 2 <= len(survivors) < 9, "the sweep finished before it could be stopped"
    for name in survivors:
        read_run(d / name, snapshots=False)
    assert not list(d.glob("*.tmp")) and not list(d.glob(".*.tmp"))
    assert sweep(d, *opts) == 0
    after = state(d)
    assert sorted(after) == NAMES and all(after[n] == survivors[n] for n in survivors)
    for n in NAMES:
        same_run_files(d / n, reference / n)


def test_a_run_claimed_by_a_live_process_is_left_to_it(reference, tmp_path, caplog_info):
    d = tmp_path / "sweep"
    shutil.copytree(reference, d)
    victim = NAMES[7]
    (d / victim).unlink()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        with open(f"/proc/{holder.pid}/stat") as fh:
            start = fh.read().rsplit(")", 1)[1].split()[19]
        (d / CLAIMS).mkdir()
        claim = d / CLAIMS / f"{victim}.claim"
        claim.write_text(json.dumps({"host": socket.gethostname(), "pid": holder.pid, "start": start,
                                     "token": "another sweep", "since": "now"}))
        assert sweep(d, "--workers", "1") == 1
        assert not (d / victim).exists() and claim.exists()
        assert f"claimed by process {holder.pid}" in caplog_info.text
    finally:
        holder.kill()
        holder.wait()
    caplog_info.clear()
    assert sweep(d, "--workers", "1") == 0                 # its holder is gone: the claim is stale
    same_run_files(d / victim, reference / victim)
    assert not claim.exists()


def test_dask_cluster_gives_the_same_files(reference, tmp_path, caplog_info):
    distributed = pytest.importorskip("distributed", reason="the Dask extra (taichi-shrink[dask]) is not installed")
    d = tmp_path / "sweep"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, env={"ENABLE_TAICHI_HEADER_PRINT": "0"}) as cluster:
        assert sweep(d, "--scheduler", cluster.scheduler_address, "--batch", "3") == 0
    assert "Dask cluster" in caplog_info.text
    assert sorted(p.name for p in d.glob("*.h5")) == NAMES
    for n in NAMES:
        same_run_files(d / n, reference / n)
    assert (d / MANIFEST).read_text().count('"file"') == 9


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("argv, words", [
    (["--L", "6", "--delta", "0,,1", "--samples", "3"], ["'--delta'", "0,,1", "empty item"]),
    (["--L", "6", "--delta", "0:1", "--samples", "3"], ["'--delta'", "start:stop:step"]),
    (["--L", "6", "--a", "0.2;0.8", "--samples", "3"], ["'--a'", "0.2;0.8"]),
    (["--L", "6", "--delta", "0,1.5", "--samples", "3"], ["'delta'", "1.5", "0 <= delta <= 1"]),
    (["--L", "6", "--delta", "0,0.5", "--samples", "0"], ["'--samples'", "0", ">= 1"]),
    (["--L", "6", "--delta", "0,0.5"], ["'--samples'", "missing"]),
    (["--L", "6", "--seeds", "/no/such/seeds.npy", "--samples", "2"], ["seeds file", "/no/such/seeds.npy"]),
    (["--L", "6,100000", "--samples", "1"], ["'L'", "100000", "too large for this machine"]),
    (["--L", "4,6", "--seeds", "SEEDS_L6", "--samples", "1"], ["seeds file", "outside the sample (0, 4)^2"]),
    (["--L", "6", "--delta", "0", "--samples", "2", "--batch", "0"], ["'--batch'", ">= 1"]),
    (["--L", "6", "--delta", "0", "--samples", "2", "--scheduler", "tcp://127.0.0.1:PORT",
      "--scheduler-timeout", "2"], ["'--scheduler'", "tcp://127.0.0.1:", "cannot be reached", "--workers"]),
])
def test_bad_input_one_line_nothing_written(tmp_path, capsys, argv, words):
    if "--scheduler" in argv:
        pytest.importorskip("distributed")
        argv = [a.replace("PORT", str(_free_port())) for a in argv]
    if "SEEDS_L6" in argv:                           # seeds that fit L = 6 but not L = 4
        seeds = tmp_path / "seeds.txt"
        np.savetxt(seeds, np.random.default_rng(0).uniform(0.5, 5.5, (36, 2)))
        argv = [str(seeds) if a == "SEEDS_L6" else a for a in argv]
    out = tmp_path / "never"
    rc = cli("sweep", *argv, "--out", str(out), "-q")
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("taichi-shrink: error:") and "\n" not in err
    for w in words:
        assert w in err, err
    assert not out.exists()


def test_runs_beyond_the_memory_stop_before_the_sweep(tmp_path, capsys, monkeypatch):
    """With the machine's memory made 100 MB: one L = 60 run fits (3,600 polygons at
    13 kB each, 47 MB), and so does one batch of four (90 MB); four at once on two or four
    workers do not (122 and 187 MB: each worker builds a lattice at the same time)."""
    import taichi_shrink.lattice as lattice
    monkeypatch.setattr(lattice, "physical_memory", lambda: 100 * 10**6)
    out = tmp_path / "never"
    args = ("--L", "60", "--delta", "0", "--samples", "4", "--until", "1e-4", "--out", str(out), "-q")
    assert cli("sweep", *args, "--workers", "2", "--batch", "2") == 2
    err = capsys.readouterr().err.strip()
    assert "'--workers' = 2 and '--batch' = 2" in err and "4 runs of L = 60 at once" in err and "\n" not in err
    assert not out.exists()
    assert lattice.memory_needed(60, 1) < 100 * 10**6 < lattice.memory_needed(60, 4) + lattice.memory_needed(60, 0)
    from taichi_shrink.params import Params
    from taichi_shrink.sweep import SweepSpec
    from taichi_shrink.sweep.runner import check_local_inputs
    spec = SweepSpec.make(Params(L=60, until=1e-4), {"delta": [0.0]}, 4)
    check_local_inputs(spec, batch=1, workers=1)            # one run at a time fits
    check_local_inputs(spec, batch=4, workers=1)            # one batch of four: 90 MB
    with pytest.raises(ParameterError, match="'--workers' = 4 .* 4 runs of L = 60 at once"):
        check_local_inputs(spec, batch=1, workers=4)        # four lattices built at once: 187 MB


def test_a_config_file_holds_the_whole_sweep(tmp_path, capsys):
    """The [sweep] table may hold every option of the sweep that is not a model parameter
    (out, workers or scheduler, batch, checkpoint_every, ...); the command line overrides it,
    a local pool there over a scheduler in the file."""
    from taichi_shrink.sweep.cli import build_parser, spec_from_args
    out = tmp_path / "sw"
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(f"L = 6\ndelta = [0.0, 0.5]\nuntil = 0.004\nstrain_rate = 5.0\n[sweep]\nsamples = 1\n"
                   f"workers = 1\ncheckpoint-every = 0.002\nout = '{out}'\n")
    assert cli("sweep", "--config", str(cfg), "-q") == 0
    assert sorted(p.name for p in out.glob("*.h5")) == ["delta=0.000_s000.h5", "delta=0.500_s000.h5"]

    def opts(*argv):
        return spec_from_args(build_parser().parse_args(["sweep", "--config", str(cfg), *argv]))[1]
    o = opts()
    assert (o["out"], o["workers"], o["checkpoint_every"], o["scheduler"]) == (str(out), 1, 0.002, None)
    o = opts("--workers", "2", "--checkpoint-every", "0.001", "--out", str(tmp_path / "other"))
    assert (o["out"], o["workers"], o["checkpoint_every"]) == (str(tmp_path / "other"), 2, 0.001)
    cfg.write_text(cfg.read_text().replace("workers = 1", "scheduler = 'tcp://127.0.0.1:1'\nscheduler_timeout = 3"))
    o = opts()
    assert (o["scheduler"], o["workers"], o["scheduler_timeout"]) == ("tcp://127.0.0.1:1", None, 3.0)
    o = opts("--workers", "2")
    assert (o["scheduler"], o["workers"]) == (None, 2)
    cfg.write_text(cfg.read_text().replace("scheduler_timeout = 3", "scheduler_timeout = 'soon'"))
    with pytest.raises(ParameterError, match="'--scheduler-timeout' = 'soon' must be a number"):
        opts()
    cfg.write_text(cfg.read_text().replace(f"out = '{out}'", ""))
    assert cli("sweep", "--config", str(cfg), "-q") == 2
    assert "option '--out' is missing" in capsys.readouterr().err


def test_missing_dask_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)        # import distributed -> ImportError
    out = tmp_path / "never"
    rc = cli("sweep", "--L", "6", "--delta", "0", "--samples", "1", "--scheduler", "tcp://127.0.0.1:1",
             "--out", str(out), "-q")
    err = capsys.readouterr().err
    assert rc == 2 and 'pip install "taichi-shrink[dask]"' in err and not out.exists()


def test_folder_of_another_sweep_is_refused(reference, tmp_path, capsys):
    d = tmp_path / "sweep"
    shutil.copytree(reference, d)
    before = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    rc = cli("sweep", "--L", "6", "--delta", "0,0.5", "--samples", "3", "--until", "0.03",
             "--strain-rate", "2", "--out", str(d), "-q")
    err = capsys.readouterr().err
    assert rc == 2
    assert "holds another sweep" in err and "--delta 0.0,0.5 here, 0.0,0.5,1.0 there" in err
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in d.iterdir()) == sorted(before)
    rc = cli("sweep", *DEFINITION[:-2], "--strain-rate", "3", "--out", str(d), "-q")
    assert rc == 2 and "--strain-rate 3.0 here, 2.0 there" in capsys.readouterr().err


def test_a_worker_runs_chunks_of_one_size_on_one_engine(ti_f64):
    """A worker keeps its engine from chunk to chunk while the sizes fit (no runtime
    restart, no new kernels), restarts the runtime for a chunk that does not fit, and
    every chunk's runs equal the same runs simulated alone."""
    from taichi_shrink import Params
    from taichi_shrink.engine import Engine
    from taichi_shrink.simulation import simulate
    from taichi_shrink.sweep import runner
    chunks = [[Params(L=20, until=0.02, strain_rate=2.0, delta=0.3, seed=s, threads=2)] for s in (0, 2)]
    chunks.append([Params(L=12, until=0.02, strain_rate=2.0, delta=0.3, seed=0, threads=2)])
    engines = []
    for chunk in chunks:
        out = runner.run_chunk(chunk, team=1)
        engines.append(runner._ENGINE)
        alone = simulate(chunk[0], team=1)
        assert np.isfinite(alone.broken_at).any()
        assert np.array_equal(out["data"][0].beams["broken_at"], alone.broken_at, equal_nan=True)
        assert np.array_equal(out["data"][0].history["kinetic_energy"], alone.data.history["kinetic_energy"])
    assert engines[1] is engines[0] and engines[2] is not engines[0]
    p = chunks[1][0]
    counts = Engine.counts(engines[0].model)
    assert engines[2].n_polygons == 144      # in a restarted runtime, where the first engine's fields are gone
    assert not engines[0].fits(counts, p.dt, p.integrator, p.tension_only, p.contacts, team=1)
