"""Where the time of a time step goes: each named kernel of ``Engine.step`` timed on its
own, the team kernel's whole step on 1 and 2 threads, and the Python-side overhead of a
real run, all in one process on the same layer.

    python benchmarks/profile_step.py [--L 80] [--steps 300] [--out benchmarks/profile_L80.md]

The layer is loaded like ``taichi-shrink bench`` does: a sudden strain of 0.8 eps_th and
``--warmup`` steps, so that beams are breaking and cracks are open (contacts active).

- *kernels*: ``predict``, ``beam_forces``, ``contact_forces``, ``gather_forces``,
  ``integrate``, ``break_beams`` launched ``--steps`` times each with serial loops (one
  thread), minus the launch cost of an empty serial kernel measured the same way; the
  per-step cost of each is the time per launch.
- *team kernel*: ``Engine.advance`` over ``--steps`` steps in one launch, with 1 and
  with 2 threads: the step as it runs (breaking checks merged into the beam pass).
- *contacts off*: the team kernel on the same layer built with ``contacts=False``
  (the difference to the rows above is the contacts' share; the cracks differ slightly).
- *run overhead*: ``Simulation.run`` of the same layer to ``--until`` against the time
  spent inside ``Engine.advance``: history records, checks, progress, Python.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _time(fn, repeats: int) -> float:
    import taichi as ti
    fn()
    ti.sync()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    ti.sync()
    return (time.perf_counter() - t0) / repeats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--until", type=float, default=0.01, help="strain of the run-overhead run")
    ap.add_argument("--out", help="also write the table (markdown) here")
    args = ap.parse_args(argv)

    import taichi as ti

    import taichi_shrink
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    taichi_shrink.init(threads=2)
    p = Params(L=args.L, seed=0)
    eps = 0.8 * p.eps_th

    def loaded(serial: bool, team: int | None = None):
        sim = Simulation([p], serial=serial, team=team)
        sim.engine.advance(0, args.warmup, 0.0, eps)
        return sim

    lines = []

    def out(s: str = "") -> None:
        print(s, flush=True)
        lines.append(s)

    sim = loaded(serial=True, team=1)
    e = sim.engine
    nb, npoly = sim.model.n_beams, sim.model.n_polygons
    broken = int(e.broken_counts().sum())
    out(f"L = {args.L}: {npoly} polygons, {nb} beams, {broken} broken after the warm-up "
        f"(strain {eps:.4g}); load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    out()

    @ti.kernel
    def empty():
        ti.loop_config(serialize=True)
        for _ in range(1):
            pass

    launch = _time(empty, args.steps)
    n = args.warmup
    kernels = [("predict", e.predict), ("beam_forces", lambda: e.beam_forces(eps)),
               ("contact_forces", e.contact_forces), ("gather_forces", e.gather_forces),
               ("integrate", e.integrate), ("break_beams", lambda: e.break_beams(eps, n))]
    # each kernel is launched many times on the same state: the ones that only read the
    # positions first, then those that move them (a repeated predict would extrapolate
    # the layer many steps ahead and open or close contacts that the step never sees)
    timing_order = ("beam_forces", "contact_forces", "gather_forces", "break_beams", "predict",
                    "integrate")
    fns = dict(kernels)
    measured = {name: max(0.0, _time(fns[name], args.steps) - launch) for name in timing_order}
    per = {name: measured[name] for name, _ in kernels}
    total = sum(per.values())
    out("| part of the step (one thread) | µs per step | share |")
    out("|---|---:|---:|")
    for name, t in per.items():
        out(f"| `{name}` | {t * 1e6:.1f} | {100 * t / total:.0f} % |")
    out(f"| sum of the six kernels | {total * 1e6:.1f} | 100 % |")
    out(f"| launch of one kernel (not included above) | {launch * 1e6:.1f} | |")
    out()

    out("| whole step | µs per step | M beam-steps/s |")
    out("|---|---:|---:|")
    out(f"| `Engine.step`: the six kernels, one launch each (serial loops) | "
        f"{(total + 6 * launch) * 1e6:.1f} | {nb / (total + 6 * launch) / 1e6:.1f} |")
    team_times = {}
    for team in (1, 2):
        s2 = loaded(serial=True, team=team)
        k = [args.warmup]

        def chunk(s2=s2, k=k):
            s2.engine.advance(k[0], args.steps, 0.0, eps)
            k[0] += args.steps
        t = _time(chunk, 3) / args.steps
        team_times[team] = t
        out(f"| team kernel, {team} thread{'s' if team > 1 else ''} ({args.steps} steps per launch) | "
            f"{t * 1e6:.1f} | {nb / t / 1e6:.1f} |")
    # the contacts' share of the team step: the same layer without contact forces
    p_free = Params(L=args.L, seed=0, contacts=False)
    for team in (1, 2):
        s3 = Simulation([p_free], serial=True, team=team)
        s3.engine.advance(0, args.warmup, 0.0, eps)
        k = [args.warmup]

        def chunk(s3=s3, k=k):
            s3.engine.advance(k[0], args.steps, 0.0, eps)
            k[0] += args.steps
        t = _time(chunk, 3) / args.steps
        out(f"| team kernel, {team} thread{'s' if team > 1 else ''}, contacts off | {t * 1e6:.1f} | "
            f"{nb / t / 1e6:.1f} |")
    out()

    # Python-side overhead of a run: everything outside Engine.advance
    pr = Params(L=args.L, seed=0, until=args.until)
    run_sim = Simulation([pr], serial=True)
    inside = [0.0, 0]
    advance = run_sim.engine.advance

    def timed_advance(*a, **kw):
        t0 = time.perf_counter()
        advance(*a, **kw)
        ti.sync()
        inside[0] += time.perf_counter() - t0
        inside[1] += 1
    run_sim.engine.advance = timed_advance
    t0 = time.perf_counter()
    run_sim.run()
    wall = time.perf_counter() - t0
    steps = run_sim.n
    out(f"run to strain {args.until:g} ({steps} steps, team of {run_sim.engine.team}): {wall:.2f} s, of which "
        f"{inside[0]:.2f} s in {inside[1]} launches of the team kernel; outside it "
        f"{(wall - inside[0]) / steps * 1e6:.1f} µs per step ({100 * (wall - inside[0]) / wall:.1f} %)")
    if args.out:
        from pathlib import Path
        Path(args.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
