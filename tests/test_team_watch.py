"""The team kernel's watch on its cores (Engine._watch_team): a team whose threads do not
get their cores, because other work shares them, says so instead of running slowly in
silence."""

import os
import shutil
import subprocess
import sys

import pytest

_SCRIPT = """
import logging, sys
logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
import taichi_shrink as ts
import taichi_shrink.runtime as runtime
from taichi_shrink.engine import engine
runtime.cores = lambda: 2          # a team of 2 on the one core that taskset leaves it
engine.TEAM_WATCH, engine.TEAM_WATCH_LAUNCH = 0.2, 0.02
ts.init(threads=int(sys.argv[1]))
ts.simulate(ts.Params(L=8, until=3e-4, strain_rate=1.0, check_every=50))
"""


@pytest.mark.skipif(shutil.which("taskset") is None or not hasattr(os, "sched_getaffinity"),
                    reason="needs taskset")
@pytest.mark.parametrize("threads", [2, 1])
def test_a_team_sharing_its_cores_warns(threads):
    """Two team threads on one core (taskset) get about one core between them: warned,
    with the cores they got and what to do. A single thread has no one to wait for and
    is not watched."""
    r = subprocess.run(["taskset", "-c", "0", sys.executable, "-c", _SCRIPT, str(threads)],
                       capture_output=True, text=True, check=True, timeout=300)
    warned = "the team kernel's 2 threads got" in r.stderr
    assert warned == (threads == 2), r.stderr[-2000:]
    if warned:
        got = float(r.stderr.split("threads got ")[1].split()[0])
        assert got < 1.5                             # one core between the two
        assert "--threads" in r.stderr


def test_two_threads_take_turns_on_the_round_trip_counter(ti_f64):
    """engine/latency.py: the two threads of a 2-thread runtime each add 1 to the counter
    n times, taking turns (the counter ends at 2 n, and no thread gave up waiting), and
    round_trip_ns gives the time of one turn; with one thread there is no one to answer,
    and it says so (None) instead of waiting."""
    import taichi_shrink as ts
    from taichi_shrink.engine import latency
    from workers import THREADS

    ts.init(arch="cpu", threads=max(THREADS, 2), precision="f64")    # restarts only if more threads
    import taichi as ti
    flag = ti.field(ti.i32, 2)
    latency._ping_pong(flag, 1000)
    assert (flag[0], flag[1]) == (2000, 0)
    t = latency.round_trip_ns(1000)
    assert t is not None and 0 < t < 1e8
    ts.init(arch="cpu", threads=1, precision="f64", force=True)
    assert latency.round_trip_ns(1000) is None
    ts.init(arch="cpu", threads=THREADS, precision="f64", force=True)
