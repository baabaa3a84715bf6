"""Two revisions of the package timed against each other, alternately, in one sitting: the
ratio is what an optimisation gained (this host's speed drifts by tens of per cent within
minutes, so only interleaved timings compare).

    python benchmarks/compare_revisions.py BASE [NEW] [--what late-step|bench|run|movie|sweep|render|lattice|compile] [--rounds 3]

BASE and NEW are git revisions (NEW: the working tree when omitted); each is checked out
into a temporary worktree and imported from there (``PYTHONPATH``), one child process per
timing, BASE and NEW alternating.

- ``late-step`` (default): the team kernel's time per step on an L = 80 layer loaded by a
  real run (δ = ``--delta``, to strain ``--late``; the state is made once, by NEW, and
  loaded by both), ``--threads`` threads, 300 steps per launch, the median of 5 launches.
- ``bench``: ``taichi-shrink bench --L L --threads T`` (``--L``, ``--threads``), its
  M beam-steps/s (higher is faster).
- ``run``: one run of the sweep protocol, ``--L`` to strain 0.05 with ``--elastic-speedup
  10`` on one thread (at time step ``--dt``: 4e-6 is the paper recipe's, render/paper.toml); the child's CPU time, Taichi start-up, lattice build and kernel
  compilation included. Round r runs seed ``--seed`` + r - 1 in both revisions: a new
  seed per round, as in a sweep, where every run has a seed of its own (a revision whose
  kernels depend on the seed's beam count compiles them for each; Taichi's offline cache
  keeps what it compiled, so pick seeds not run before to see that).
- ``lattice``: the median time of ``build_lattice`` for five seeds from ``--seed`` at ``--L``.
- ``render``: the median time of 40 strain frames of an L = 80 layer with a made-up crack
  network (``benchmarks/bench_render.py``'s states), 1024 x 1024 pixels, 2 threads.
- ``sweep``: a sweep of the paper's protocol, ``taichi-shrink sweep --L 80 --delta 0,0.6
  --samples S --batch 1 --elastic-speedup 10 --until 0.05`` (two workers of one thread,
  S runs each, at time step ``--dt``); the CPU time of the sweep and its workers per run,
  and the wall time.
  Each round has seeds of its own (``--base-seed``), the same in both revisions.
- ``compile``: a Simulation of an L = ``--L`` layer (default 80) built and its first ten
  steps run by the team kernel on ``--threads`` threads, in a process whose Taichi
  offline cache is a new, empty folder, so that every kernel it needs is compiled: the
  seconds from ``Simulation(...)`` to the end of those steps (Taichi's start-up and the
  lattice build included; what a first run on a fresh machine pays).
- ``movie``: the demo's run (``taichi-shrink run --L 80 --until 0.05 --movie m.mp4``: 2
  threads, 201 frames); the wall time of ``Simulation.run``, the renderer built and
  compiled before it as the command line does. ``benchmarks/bench_movie.py`` splits the
  cost of a movie into its parts.

Prints each timing, then the median per revision and NEW/BASE.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CHILD = r'''
import json, resource, sys, time
import numpy as np
args = json.loads(sys.argv[1])
import taichi as ti
import taichi_shrink
from taichi_shrink.params import Params
from taichi_shrink.simulation import Simulation
FIELDS = ("q_corrected", "beam_intact", "beam_broken_at", "beam_broken_step", "sample_broken")
if args["what"] == "make-state":
    taichi_shrink.init(threads=2)
    run = Simulation([Params(L=80, seed=0, delta=args["delta"], until=args["late"])])
    run.run()
    d = {f"q{k}": f.to_numpy() for k, f in enumerate(run.engine.q)}
    d.update({n: getattr(run.engine, n).to_numpy() for n in FIELDS})
    np.savez(args["state"], n=run.n, **d)
    print(json.dumps({"broken": int((d["beam_intact"][:run.model.n_beams] == 0).sum())}))
elif args["what"] == "late-step":
    team = args["threads"]
    taichi_shrink.init(threads=team)
    d = np.load(args["state"])
    p = Params(L=80, seed=0, delta=args["delta"])
    sim = Simulation([p], serial=True, team=team)
    def load(field, a):
        # the revisions may allocate the beam arrays at other lengths: the first entries
        # are the beams, the rest keeps its reset value
        cur = field.to_numpy()
        k = min(len(cur), len(a))
        cur[:k] = a[:k]
        field.from_numpy(cur)
    for k, f in enumerate(sim.engine.q):
        load(f, d[f"q{k}"])
    for name in FIELDS:
        load(getattr(sim.engine, name), d[name])
    per, n = p.strain_rate * p.dt, int(d["n"])
    sim.engine.advance(n, 50, per, 0.0)
    ti.sync()
    n += 50
    t = []
    for _ in range(5):
        t0 = time.perf_counter()
        sim.engine.advance(n, 300, per, 0.0)
        ti.sync()
        n += 300
        t.append((time.perf_counter() - t0) / 300 * 1e6)
    print(json.dumps({"value": sorted(t)[2], "unit": "us per step"}))
elif args["what"] == "compile":
    taichi_shrink.init(threads=args["threads"])
    t0 = time.perf_counter()
    sim = Simulation([Params(L=args["L"], seed=args["seed"])], team=args["threads"])
    sim.engine.advance(0, 10, 1e-6, 0.0)
    ti.sync()
    print(json.dumps({"value": time.perf_counter() - t0, "unit": "s to build and compile"}))
elif args["what"] == "movie":
    import tempfile
    from taichi_shrink.viz.movie import LiveOutput
    taichi_shrink.init(threads=2)
    sim = Simulation([Params(L=args["L"], seed=args["seed"], until=0.05)])
    with tempfile.TemporaryDirectory() as tmp:
        live = LiveOutput(sim.lattices[0], sim.specs[0].eps_th, movie=f"{tmp}/m.mp4", until=0.05)
        live.prepare()
        t0 = time.perf_counter()
        sim.run(observers=[live])
        wall = time.perf_counter() - t0
    print(json.dumps({"value": wall, "unit": "s per run with a movie"}))
elif args["what"] == "bench":
    import subprocess, tempfile
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "taichi_shrink", "bench", "--L", str(args["L"]),
                        "--threads", str(args["threads"]), "--json", f"{tmp}/b.json"],
                       check=True, capture_output=True)
        with open(f"{tmp}/b.json") as fh:
            r = json.load(fh)
    print(json.dumps({"value": r["beam_steps_per_s"] / 1e6, "unit": "M beam-steps/s"}))
elif args["what"] == "lattice":
    from taichi_shrink.lattice import build_lattice
    build_lattice(Params(L=8, seed=0))                  # imports and first calls
    t = []
    for k in range(5):
        t0 = time.perf_counter()
        build_lattice(Params(L=args["L"], seed=args["seed"] + k))
        t.append(time.perf_counter() - t0)
    print(json.dumps({"value": 1e3 * float(np.median(t)), "unit": f"ms per L = {args['L']} lattice"}))
elif args["what"] == "render":
    sys.path.insert(0, "benchmarks")
    from bench_render import crack_state
    from taichi_shrink.lattice import build_lattice
    from taichi_shrink.viz.frames import FrameRenderer
    taichi_shrink.init(threads=2)
    lat = build_lattice(Params(L=args["L"], a=0.8, seed=1))
    renderer = FrameRenderer(lat, 0.03)
    t = []
    for k in range(42):
        state = crack_state(lat, np.random.default_rng(k % 6))
        t0 = time.perf_counter()
        renderer.render("strain", **state)
        t.append(time.perf_counter() - t0)
    print(json.dumps({"value": 1e3 * float(np.median(t[2:])), "unit": "ms per strain frame"}))
elif args["what"] == "sweep":
    import subprocess, tempfile
    n = 2 * args["samples"]
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-c", "import sys; from taichi_shrink.cli import main; sys.exit(main())",
               "sweep", "--L", str(args["L"]), "--delta", "0,0.6", "--samples", str(args["samples"]),
               "--batch", "1", "--elastic-speedup", "10", "--until", "0.05",
               "--base-seed", str(args["seed"]), "--out", f"{tmp}/sweep", "-q"]
        if args["dt"]:
            cmd += ["--dt", str(args["dt"])]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        wall = time.perf_counter() - t0
    cpu = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(json.dumps({"value": (cpu.ru_utime + cpu.ru_stime) / n, "unit": "CPU-s per run",
                      "note": f"{wall:.1f} s wall for {n} runs"}))
else:
    taichi_shrink.init(threads=1)
    p = Params(L=args["L"], seed=args["seed"], delta=args["delta"], until=0.05, elastic_speedup=10,
               **({"dt": args["dt"]} if args["dt"] else {}))
    sim = Simulation([p])
    sim.run()
    cpu = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"value": cpu.ru_utime + cpu.ru_stime, "unit": "CPU-s per run"}))
'''


def _worktree(rev: str, where: Path) -> Path:
    path = where / rev.replace("/", "_")
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-f", str(path), rev],
                   check=True, capture_output=True)
    return path


def _child(src: Path, args: dict) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    with tempfile.TemporaryDirectory(prefix="ts-cache-") as cache:
        if args["what"] == "compile":            # an empty kernel cache of its own
            env["TI_OFFLINE_CACHE_FILE_PATH"] = cache
        out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(args)], cwd=src, env=env,
                             check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("base")
    ap.add_argument("new", nargs="?", help="default: the working tree")
    ap.add_argument("--what", choices=("late-step", "bench", "run", "movie", "sweep", "render", "lattice", "compile"), default="late-step")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="late-step, bench, compile: team threads")
    ap.add_argument("--delta", type=float, default=0.6)
    ap.add_argument("--late", type=float, default=0.045, help="late-step: strain of the state")
    ap.add_argument("--L", type=int, default=80, help="bench, run, movie, sweep, lattice, render, compile: lattice size")
    ap.add_argument("--seed", type=int, default=0, help="run, sweep: the first round's seed")
    ap.add_argument("--samples", type=int, default=3, help="sweep: samples per delta")
    ap.add_argument("--dt", type=float, default=None,
                    help="run, sweep: the time step [s] (default: the package's; 4e-6: the paper recipe's)")
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="ts-compare-") as tmp:
        tmp = Path(tmp)
        trees = {"base": _worktree(args.base, tmp)}
        trees["new"] = _worktree(args.new, tmp) if args.new else ROOT
        job = {"what": args.what, "threads": args.threads, "delta": args.delta, "late": args.late,
               "L": args.L, "seed": args.seed, "samples": args.samples, "dt": args.dt, "state": str(tmp / "state.npz")}
        try:
            if args.what == "late-step":
                made = _child(trees["new"], dict(job, what="make-state"))
                print(f"state: L = 80, delta = {args.delta:g}, strain {args.late:g}, "
                      f"{made['broken']} beams broken")
            values: dict[str, list[float]] = {"base": [], "new": []}
            unit = ""
            for r in range(args.rounds):
                for name in ("base", "new"):
                    seed = args.seed + r * (2 * args.samples if args.what == "sweep" else 1)
                    res = _child(trees[name], dict(job, seed=seed))
                    values[name].append(res["value"])
                    unit = res["unit"]
                    note = f" ({res['note']})" if "note" in res else ""
                    print(f"round {r + 1}: {name:4s} {res['value']:.1f} {unit}{note}", flush=True)
            med = {k: statistics.median(v) for k, v in values.items()}
            label = {"base": args.base, "new": args.new or "working tree"}
            for k in ("base", "new"):
                print(f"median {label[k]}: {med[k]:.1f} {unit}")
            print(f"new / base: {med['new'] / med['base']:.3f}")
        finally:
            for name, path in trees.items():
                if path != ROOT:
                    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(path)],
                                   capture_output=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
