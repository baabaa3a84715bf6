"""How long two team threads take to hear from each other: a ping-pong on one counter.

The team kernel's threads meet at a spin barrier twice per step and exchange the
polygons and slots along the border of their ranges, so a small layer's step costs a few
of these round trips on top of its arithmetic. On a virtual machine the two CPUs it
shows may lie on one core complex of the host, sharing an L3 cache, or on two, and the
host may move them while a process runs: on the AMD EPYC of benchmarks/OPTIMISATION.md
the round trip measured ~0.15–0.18 µs at some times and ~0.41–0.55 µs at others, and an L = 20
layer's rate on two threads moved with it while large layers' did not
(OPTIMISATION.md 91). :func:`round_trip_ns` measures it where a timing is taken, so that
timings are read with it.
"""

import time

import taichi as ti

#: Taichi's CPU backend hands a parallel range-for out in blocks of at least 512
#: iterations (as the team kernel's TEAM_SPREAD): 2 x 512 iterations give two threads
#: one block each
_SPREAD = 512
#: spins a thread waits for the other before it gives up
_PATIENCE = 1 << 27

_flag: dict = {}          # the counter, by the runtime it lives in


@ti.kernel
def _ping_pong(flag: ti.template(), n: ti.i32):
    """Threads 0 and 1 take turns n times: thread w adds 1 to the counter when it reads
    2 i + w, for i = 0 ... n - 1. A thread that waits _PATIENCE spins sets flag[1]."""
    for t in range(2 * _SPREAD):
        if t % _SPREAD == 0:
            w = t // _SPREAD
            i = 0
            while i < n:
                target = 2 * i + w
                spins = 0
                while ti.atomic_add(flag[0], 0) != target and spins < _PATIENCE:
                    spins += 1
                if spins >= _PATIENCE or ti.atomic_or(flag[1], 0) != 0:
                    ti.atomic_or(flag[1], 1)
                    i = n
                else:
                    ti.atomic_add(flag[0], 1)
                    i += 1


def round_trip_ns(n: int = 100_000) -> float | None:
    """The median [ns] over three launches of a round trip between two threads of the
    current Taichi runtime (CPU, at least two threads): one thread's write seen by the
    other and answered, n times per launch. None where the runtime has one thread, runs
    on a GPU, or a thread did not start (it waited ~10^8 spins)."""
    from ..runtime import current
    state = current() or {}
    if state.get("arch", "cpu") != "cpu" or int(state.get("threads", 1)) < 2:
        return None
    if _flag.get("runtime") is not state:          # a new runtime drops the old one's fields
        _flag.update(runtime=state, field=ti.field(ti.i32, 2))
    flag = _flag["field"]
    times = []
    for _ in range(3):
        flag[0], flag[1] = 0, 0
        ti.sync()
        t0 = time.perf_counter()
        _ping_pong(flag, n)
        ti.sync()
        times.append(time.perf_counter() - t0)
        if flag[1]:
            return None
    return sorted(times)[1] / n * 1e9
