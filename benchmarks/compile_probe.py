"""Kernel compilation per Simulation: four small Simulations made one after the other in
one process, with the time to build each and to run its first chunk of steps (which
compiles, or loads from Taichi's offline cache, the engine's kernels). Run it twice: the
first run shows the cost with a cold cache, the second with a warm one; or give it an
empty cache of its own. ``--profile`` then prints Taichi's scoped profiler (where its
compilation spends the time: its IR passes, LLVM).

    python benchmarks/compile_probe.py
    TI_OFFLINE_CACHE_FILE_PATH=$(mktemp -d) python benchmarks/compile_probe.py --profile
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", action="store_true", help="print Taichi's scoped profiler at the end")
    args = ap.parse_args(argv)
    import taichi as ti

    import taichi_shrink
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    taichi_shrink.init("cpu", 0, "f64")
    for k, p in enumerate([Params(L=8, seed=1), Params(L=8, seed=1), Params(L=8, seed=2), Params(L=10, seed=1)]):
        t0 = time.perf_counter()
        sim = Simulation(p)
        t1 = time.perf_counter()
        sim.engine.advance(0, 10, 1e-6, 0.0)
        ti.sync()
        t2 = time.perf_counter()
        print(f"Simulation {k} (L = {p.L}, seed {p.seed}): build {t1 - t0:.2f} s, first chunk {t2 - t1:.2f} s")
    if args.profile:
        ti.profiler.print_scoped_profiler_info()
    return 0


if __name__ == "__main__":
    sys.exit(main())
