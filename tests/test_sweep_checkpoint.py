"""A long single run checkpoints; killed with SIGKILL and resumed, its result is
bit-identical to the uninterrupted run."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from taichi_shrink import Params
from taichi_shrink.errors import InputFileError
from taichi_shrink.runfile import read_run
from taichi_shrink.simulation import Simulation, simulate

PARAMS = dict(L=8, delta=0.5, seed=11, until=0.04, strain_rate=1.0, threads=1)


def _checkpoint_strain(path) -> float:
    return Simulation.checkpoint_strain(path)


def test_killed_run_resumes_bit_identically(ti_f64, tmp_path, caplog):
    ckpt = tmp_path / "run.ckpt.npz"
    whole_file = tmp_path / "whole.h5"
    env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}
    script = textwrap.dedent("""
        import sys
        import taichi_shrink as ts
        from taichi_shrink.simulation import simulate
        ts.init(threads=1)
        p = ts.Params(**{params!r})
        if sys.argv[1] == "whole":
            simulate(p, out=sys.argv[2])
        else:
            simulate(p, checkpoint=sys.argv[2], checkpoint_every=0.004)
    """).format(params=PARAMS)
    # the uninterrupted run, alongside the one that is killed
    whole_proc = subprocess.Popen([sys.executable, "-c", script, "whole", str(whole_file)], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    proc = subprocess.Popen([sys.executable, "-c", script, "killed", str(ckpt)], start_new_session=True,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    try:
        # kill it after its second checkpoint, well before the end
        while not (ckpt.exists() and _safe_strain(ckpt) >= 0.008):
            assert proc.poll() is None, f"the run ended before it was killed: {proc.stderr.read().decode()}"
            assert time.monotonic() - t0 < 120, "no checkpoint in 120 s"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    at = _checkpoint_strain(ckpt)
    assert 0 < at < PARAMS["until"]

    caplog.set_level(logging.INFO, logger="taichi_shrink")
    resumed = simulate(Params(**PARAMS), checkpoint=ckpt, checkpoint_every=0.004, resume=True)
    assert "resuming from" in caplog.text
    assert not ckpt.exists()                       # removed when the run completes
    assert whole_proc.wait(timeout=300) == 0, whole_proc.stderr.read().decode()
    whole_proc.stderr.close()
    whole = read_run(whole_file, snapshots=False)
    assert np.isfinite(whole.broken_at).sum() > 0
    assert np.array_equal(resumed.broken_at, whole.broken_at, equal_nan=True)
    assert np.array_equal(resumed.data.beams["broken_step"], whole.beams["broken_step"])
    for k in ("step", "strain", "broken", "kinetic_energy"):
        assert np.array_equal(resumed.data.history[k], whole.history[k]), k
    assert resumed.steps == whole.attrs["steps"]


def _safe_strain(path) -> float:
    try:
        return _checkpoint_strain(path)
    except InputFileError:
        return -1.0        # replaced while being read
