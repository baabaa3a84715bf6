"""How fast the wavefront kernel could be at L = 320 if a thread reused its band of the
layer more (more steps swept together) or kept a smaller band (a shorter lag): a probe of
the ceiling, not a schedule to use.

    python benchmarks/probe_wave_reuse.py [--L 320] [--depths 8,16,32] [--lags 12,7,5,3] [--rounds 4]

One layer, loaded as ``taichi-shrink bench`` loads it (a sudden strain of 0.8 eps_th and
500 steps); one engine per depth (``WAVE_DEPTH``, which overrides the team's own depth,
set before the engine's kernel compiles), each run with every lag of ``--lags`` that its depth allows (lag x depth
blocks at most), the lag field set by hand. Every launch starts from the same state
(positions, their derivatives and the beams' intact flags copied back) and runs
``--steps`` steps; launches alternate, the order reversed every round.

A lag below the layer's own (the engine's, for the layer stored by levels: engine/order.py; printed)
lets blocks of neighbouring steps race over shared polygons: those launches compute
wrong states and are timed only, for the work they do is the same. A thread's band of
the layer is about (depth / threads) x lag blocks of WAVE_BLOCK polygons; the layer is read from
memory about once per depth / threads steps. The wavefront kernel keeps each step's
slots in a ring sized for the layer's own lag (``Engine.slot_ring``): longer lags, whose
live slots would not fit it, are left out (the default ``--lags`` predate the ring and
the layer stored by levels, whose lag at L = 320 is 4).
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=320)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--depths", default="8,16,32")
    ap.add_argument("--lags", default="12,7,5,3")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=192, help="steps per launch (a multiple of every depth)")
    args = ap.parse_args(argv)
    depths = [int(x) for x in args.depths.split(",")]
    lags = [int(x) for x in args.lags.split(",")]
    if any(args.steps % d for d in depths):
        raise SystemExit(f"--steps {args.steps} is not a multiple of every depth {depths}")

    import taichi as ti

    import taichi_shrink
    from taichi_shrink.engine import Engine
    from taichi_shrink.engine import engine as engine_module
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    taichi_shrink.init(threads=args.threads)
    p = Params(L=args.L, seed=0)
    eps = 0.8 * p.eps_th
    sim = Simulation([p], serial=True, team=args.threads)
    model = sim.model
    plan_lag = int(sim.engine.wave_lag[None])        # the engine's (its layer stored by levels)
    blocks = -(-model.n_polygons // engine_module.WAVE_BLOCK)
    sim.engine.advance(0, 500, 0.0, eps)
    state = [f.to_numpy() for f in sim.engine.q] + [sim.engine.q_corrected.to_numpy()]
    intact = sim.engine.beam_intact.to_numpy()
    default_depth = engine_module.WAVE_DEPTH
    engines = {}
    try:
        for d in depths:
            engine_module.WAVE_DEPTH = d          # read when the kernel compiles (its first launch)
            e = Engine(model, p.dt, p.integrator, p.tension_only, p.contacts, serial=True, team=args.threads)
            if not e.wave:
                raise SystemExit(f"L = {args.L}: the wavefront kernel does not run this layer at depth {d}")
            e.advance(0, d, 0.0, eps)
            ti.sync()
            engines[d] = e
    finally:
        engine_module.WAVE_DEPTH = default_depth
    # a lag longer than the layer's own needs more slots per step than the engine's ring
    # holds (Engine.slot_ring, sized for the layer's lag): those cases are left out
    fits = {(d, g): engine_module.ring_width(engines[d]._store, g) <= engines[d].slot_ring.shape[1]
            for d in depths for g in lags}
    left = [c for c, ok in fits.items() if not ok]
    if left:
        print(f"left out (lag longer than the slot ring holds): {left}")
    cases = [(d, g) for d in depths for g in lags if d * g <= blocks and fits[(d, g)]]
    rates: dict[tuple[int, int], list[float]] = {c: [] for c in cases}
    B = model.n_beams
    for r in range(args.rounds):
        for d, g in (cases if r % 2 == 0 else cases[::-1]):
            e = engines[d]
            for f, a in zip(list(e.q) + [e.q_corrected], state):
                f.from_numpy(a)
            e.beam_intact.from_numpy(intact)
            e.wave_lag[None] = g
            ti.sync()
            t0 = time.perf_counter()
            e.advance(500, args.steps, 0.0, eps)
            ti.sync()
            rates[(d, g)].append(B * args.steps / (time.perf_counter() - t0) / 1e6)
    print(f"L = {args.L}: {model.n_polygons} polygons, {B} beams, {blocks} blocks of "
          f"{engine_module.WAVE_BLOCK}; the layer's own lag {plan_lag} blocks, depth {sim.engine.wave_depth} "
          f"in use; {args.threads} threads, {args.steps} steps per launch, {args.rounds} rounds")
    print()
    print("| depth | lag | band per thread [polygons] | M beam-steps/s, median | rounds | states |")
    print("|---:|---:|---:|---:|---|---|")
    for d, g in cases:
        band = d // args.threads * g * engine_module.WAVE_BLOCK
        print(f"| {d} | {g} | {band} | {statistics.median(rates[(d, g)]):.1f} | "
              f"{', '.join(f'{x:.1f}' for x in rates[(d, g)])} | {'right' if g >= plan_lag else 'wrong (race)'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
