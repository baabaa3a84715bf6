"""Benchmark of the fragment analysis (issue 3).

1. History speed: the fragment statistics of one L = 80 run on a grid of 500 strains
   (reverse union-find, :class:`taichi_shrink.analysis.FragmentHistory`), in memory and
   from the run file.
2. Ensemble: 200 run files of L = 40 analysed by :class:`taichi_shrink.analysis.Ensemble`
   (grid of 200 strains) and by ``taichi-shrink analyze`` (``cmd_analyze``) to a CSV.

The run files are synthetic by default (:func:`taichi_shrink.analysis.synthetic.synthetic_run`:
a real random Voronoi lattice and a random breaking sequence with the engine's file layout;
the analysis cost depends on the number of polygons, beams and breaks, not on the physics).
``--real-history`` simulates the L = 80 run with the Taichi engine instead (minutes on a CPU).

Run::

    python benchmarks/bench_analysis.py                 # defaults below
    python benchmarks/bench_analysis.py --runs 20       # a quicker look
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_history(L: int, n_strains: int, workdir: Path, real: bool, repeat: int) -> None:
    from taichi_shrink.analysis import BeamNetwork, FragmentHistory, strain_grid
    from taichi_shrink.analysis.synthetic import synthetic_run
    from taichi_shrink.runfile import write_run

    path = workdir / f"history_L{L}.h5"
    if real:
        import taichi_shrink
        from taichi_shrink.params import Params
        taichi_shrink.init(arch="cpu")
        t = time.perf_counter()
        taichi_shrink.simulate(Params(L=L, delta=0.5, until=0.05, seed=1), out=str(path))
        print(f"simulated the L={L} run in {time.perf_counter() - t:.1f} s (Taichi engine)")
        kind = "real (Taichi engine)"
    else:
        write_run(path, synthetic_run(L=L, seed=1, delta=0.5))
        kind = "synthetic"
    net = BeamNetwork.from_run(path)
    grid = strain_grid(net.final_strain, n_strains)
    nbroken = int(np.isfinite(net.beam_broken_at).sum())
    t_mem = _best(lambda: FragmentHistory().compute(net).at(grid), repeat)
    t_file = _best(lambda: FragmentHistory().compute(path).at(grid), repeat)
    print(f"history, {kind} run, L={L}: N={net.n_polygons} polygons, B={net.n_beams} beams, "
          f"{nbroken} broken; {n_strains} strains")
    print(f"  in memory:        {1e3 * t_mem:8.1f} ms  (best of {repeat})")
    print(f"  from the file:    {1e3 * t_file:8.1f} ms  (read + history + {n_strains} strains)")


def bench_ensemble(n_runs: int, L: int, grid: int, workdir: Path) -> None:
    import argparse as ap

    from taichi_shrink.analysis import Ensemble
    from taichi_shrink.analysis.cli import add_analyze_arguments, cmd_analyze
    from taichi_shrink.analysis.synthetic import synthetic_run
    from taichi_shrink.runfile import write_run

    d = workdir / f"ensemble_L{L}"
    d.mkdir(exist_ok=True)
    deltas = np.linspace(0.1, 0.9, 5)
    t = time.perf_counter()
    files = []
    for k in range(n_runs):
        p = d / f"run_{k:04d}.h5"
        if not p.exists():
            write_run(p, synthetic_run(L=L, seed=k, delta=float(deltas[k % len(deltas)])))
        files.append(str(p))
    print(f"ensemble: {n_runs} synthetic run files of L={L} ({len(deltas)} deltas) "
          f"ready in {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    ens = Ensemble(grid=grid).compute(files)
    t_ens = time.perf_counter() - t
    s = ens.summary()
    print(f"  Ensemble(grid={grid}).compute: {t_ens:6.2f} s  ({1e3 * t_ens / n_runs:.1f} ms per run; "
          f"{len(ens.groups)} groups)")
    for k in range(len(s["delta"])):
        print(f"    delta={s['delta'][k]:.2f}  n={s['n_runs'][k]:3d}  eps_k={s['eps_k_mean'][k]:.5f}"
              f"±{s['eps_k_std'][k]:.5f}  eps_c={s['eps_c_mean'][k]:.5f}±{s['eps_c_std'][k]:.5f}"
              f"  max M_av={s['M_av_max'][k]:.2f}±{s['M_av_max_sem'][k]:.2f}")
    out = workdir / "stats.csv"
    args = add_analyze_arguments(ap.ArgumentParser()).parse_args([*files, "--grid", str(grid), "--out", str(out)])
    t = time.perf_counter()
    cmd_analyze(args)
    t_cli = time.perf_counter() - t
    print(f"  taichi-shrink analyze <{n_runs} files> --grid {grid} --out stats.csv: {t_cli:6.2f} s "
          f"({os.path.getsize(out) / 1e6:.1f} MB)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--history-L", type=int, default=80)
    ap.add_argument("--strains", type=int, default=500)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--ensemble-L", type=int, default=40)
    ap.add_argument("--grid", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--real-history", action="store_true", help="simulate the history run with the engine")
    ap.add_argument("--workdir", default=None, help="keep the run files here (default: a temporary folder)")
    a = ap.parse_args()
    print(f"python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        wd = Path(a.workdir) if a.workdir else Path(tmp)
        wd.mkdir(parents=True, exist_ok=True)
        bench_history(a.history_L, a.strains, wd, a.real_history, a.repeat)
        if a.runs > 0:
            bench_ensemble(a.runs, a.ensemble_L, a.grid, wd)


if __name__ == "__main__":
    main()
