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


sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_schedules import alternation_args, bench_layer, race, ratio_cells, twin_engine  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    alternation_args(ap, "80,256,320", 12)
    ap.add_argument("--batch", type=int, default=1)
    args = ap.parse_args(argv)

    import taichi_shrink

    taichi_shrink.init(threads=args.threads)
    print("| L | kernel | staggered [M beam-steps/s] | back to back | staggered / back to back, "
          "median (quartiles) | staggered faster |")
    print("|---:|---|---:|---:|---:|---:|")
    for L in (int(x) for x in args.L.split(",")):
        sim, eps = bench_layer(L, args.batch, args.threads)
        other = twin_engine(sim, args.threads, stagger=False)
        t = race({"staggered": sim.engine, "back to back": other}, sim.model.n_beams, eps, args, L)
        kernel = "wavefront" if sim.engine.wave else "team"
        print(f"| {L} x {args.batch} | {kernel} | " + ratio_cells(t, "staggered", "back to back"), flush=True)
        del sim, other
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
