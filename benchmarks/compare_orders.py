"""The wavefront kernel as it runs (the layer stored by levels, engine/order.py, blocks of
WAVE_BLOCK polygons) against the same kernel with the layer in the model's order
(``--other model``, the default) or in either order with blocks of N polygons
(``--other levels:N``, ``--other model:N``), and with D steps swept together
(``--other levels:N:D``) instead of the team's own depth, in one process on the same layer state (a
batch of ``--batch`` samples, seeds 0, 1, ...): their launches alternate (the order flipped
every round), so a slow spell of the shared machine hits both alike; prints the lag of
each, the median throughput of each, and the median and quartiles of the per-round ratio.

    python benchmarks/compare_orders.py [--L 320] [--batch 1] [--other model|levels:N|model:N|levels:N:D]
                                        [--threads 2] [--rounds 16] [--beam-steps 4e6]

The layer is loaded like ``taichi-shrink bench`` does (a sudden strain of 0.8 eps_th and
500 steps, so that beams break and cracks are open); each launch runs about
``--beam-steps`` beam-steps (a multiple of the wavefront kernel's depth). Both engines must end in
the same state, bit for bit (positions, broken_at), which is checked.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_schedules import alternation_args, bench_layer, race, ratio_cells, twin_engine  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    alternation_args(ap, "320", 16)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--other", default="model",
                    help="the other engine: model (the model's order), or levels:N or model:N (blocks of N), "
                         "or levels:N:D, model:N:D (and D steps swept together)")
    args = ap.parse_args(argv)
    storage, _, rest = args.other.partition(":")
    block, _, depth = rest.partition(":")
    if storage not in ("model", "levels") or (block and not (block.isdigit() and int(block) > 0)) \
            or (depth and not (depth.isdigit() and int(depth) > 0)) or (storage == "levels" and not block):
        ap.error(f"--other {args.other}: give model, levels:N, model:N, levels:N:D or model:N:D (N a positive "
                 f"block size, D a positive number of steps)")

    import taichi_shrink
    from taichi_shrink.engine import engine as engine_module

    taichi_shrink.init(threads=args.threads)
    other = ("the model's order" if storage == "model" else "by levels") + (f", blocks of {block}" if block else "") \
        + (f", {depth} steps together" if depth else "")
    print(f"| L | lag as it runs [blocks of {engine_module.WAVE_BLOCK}] | lag, {other} | as it runs "
          f"[M beam-steps/s] | {other} | as it runs / {other}, median (quartiles) | as it runs faster |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for L in (int(x) for x in args.L.split(",")):
        sim, eps = bench_layer(L, args.batch, args.threads)
        default_block, default_depth = engine_module.WAVE_BLOCK, engine_module.WAVE_DEPTH
        try:                       # block size and depth are read when an engine is built and compiled
            if block:
                engine_module.WAVE_BLOCK = int(block)
            if depth:
                engine_module.WAVE_DEPTH = int(depth)
            other_engine = twin_engine(sim, args.threads, storage=storage)
            other_engine.advance(0, other_engine.wave_depth, 0.0, eps)     # compiles its kernel
            other_engine.reset()
        finally:
            engine_module.WAVE_BLOCK, engine_module.WAVE_DEPTH = default_block, default_depth
        engines = {"levels": sim.engine, "model": other_engine}
        if not all(e.wave for e in engines.values()):
            print(f"| {L} x {args.batch} | | | (the wavefront kernel does not run for this layer) | | | |")
            continue
        lags = {k: int(e.wave_lag[None]) for k, e in engines.items()}
        t = race(engines, sim.model.n_beams, eps, args, L)
        print(f"| {L} x {args.batch} | {lags['levels']} | {lags['model']} | " + ratio_cells(t, "levels", "model"),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
