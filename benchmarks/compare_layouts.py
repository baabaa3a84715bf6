"""The engine's fields as it lays them out, every array starting at its own cache set
(engine/layout.py), against the same fields back to back (``Engine(..., stagger=False)``),
in one process on the same layer state: their launches alternate (the order flipped every
round), so a slow spell of the shared machine hits both alike; prints the median
throughput of each and the median and quartiles of the per-round ratio.

    python benchmarks/compare_layouts.py [--L 80,256,320] [--batch 1] [--threads 2]
                                         [--rounds 12] [--beam-steps 4e6]

Each engine runs the kernel it chooses for the layer (the team kernel, or the wavefront
kernel from 65,536 polygons). The layer is loaded like ``taichi-shrink bench`` does (a
sudden strain of 0.8 eps_th and 500 steps, so that beams break and cracks are open); each
launch runs about ``--beam-steps`` beam-steps. Both engines must end in the same state,
bit for bit (positions, broken_at), which is checked.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_schedules import time_alternated  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", default="80,256,320")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--beam-steps", type=float, default=4e6)
    ap.add_argument("--batch", type=int, default=1)
    args = ap.parse_args(argv)

    import taichi_shrink
    from taichi_shrink.engine import Engine
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    taichi_shrink.init(threads=args.threads)
    print("| L | kernel | staggered [M beam-steps/s] | back to back | staggered / back to back, "
          "median (quartiles) | staggered faster |")
    print("|---:|---|---:|---:|---:|---:|")
    for L in (int(x) for x in args.L.split(",")):
        ps = [Params(L=L, seed=s) for s in range(args.batch)]
        p = ps[0]
        eps = 0.8 * p.eps_th
        sim = Simulation(ps, serial=True, team=args.threads)
        other = Engine(sim.model, p.dt, p.integrator, p.tension_only, p.contacts, serial=True,
                       team=args.threads, stagger=False)
        engines = {"staggered": sim.engine, "back to back": other}
        for e in engines.values():
            e.advance(0, 500, 0.0, eps)
        t = time_alternated(engines, sim.model.n_beams, eps, args.rounds, args.beam_steps)
        a, b = sim.engine, other
        same = np.array_equal(a.get_q(0), b.get_q(0)) and all(
            np.array_equal(x, y, equal_nan=True) for x, y in zip(a.broken(), b.broken()))
        if not same:
            raise SystemExit(f"L = {L}: the two engines' states differ")
        ratio = np.array(t["staggered"]) / np.array(t["back to back"])
        q1, q3 = np.quantile(ratio, [0.25, 0.75])
        kernel = "wavefront" if a.wave else "team"
        print(f"| {L} x {args.batch} | {kernel} | {np.median(t['staggered']):.1f} | "
              f"{np.median(t['back to back']):.1f} | {np.median(ratio):.3f} ({q1:.3f}–{q3:.3f}) | "
              f"{(ratio > 1).sum()} of {ratio.size} |", flush=True)
        del sim, other
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
