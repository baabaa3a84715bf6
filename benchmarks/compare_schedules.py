"""The wavefront kernel against the team kernel, in one process on the same layer state:
their launches alternate (the order flipped every round), so a slow spell of the shared
machine hits both alike; prints the median throughput of each and the median and
quartiles of the per-round ratio.

    python benchmarks/compare_schedules.py [--L 80,160,320] [--batch 1] [--threads 2] [--rounds 16] [--beam-steps 4e6]

The layer is loaded like ``taichi-shrink bench`` does (a sudden strain of 0.8 eps_th and
500 steps, so that beams break and cracks are open); each launch runs about
``--beam-steps`` beam-steps (a multiple of the wavefront kernel's depth). Both engines must end in
the same state, bit for bit, which is checked. The wavefront kernel's engine is built as
where it runs by default (the layer stored by levels, its ring of slots sized for it),
also for sizes the threshold leaves to the team kernel.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def time_alternated(engines: dict, n_beams: int, eps: float, rounds: int, beam_steps: float,
                    n0: int = 500) -> dict[str, list[float]]:
    """M beam-steps/s of each engine's launches, held at strain ``eps`` from step ``n0``:
    launches of about ``beam_steps`` beam-steps (a multiple of every engine's wavefront
    depth), one per engine per round, in an order flipped every round."""
    import math

    import taichi as ti

    depth = math.lcm(*(e.wave_depth for e in engines.values()))
    steps = max(depth, int(beam_steps / n_beams) // depth * depth)
    t: dict[str, list[float]] = {k: [] for k in engines}
    n = n0
    for r in range(rounds):
        order = list(engines.items()) if r % 2 == 0 else list(reversed(engines.items()))
        for k, e in order:
            ti.sync()
            t0 = time.perf_counter()
            e.advance(n, steps, 0.0, eps)
            ti.sync()
            t[k].append(n_beams * steps / (time.perf_counter() - t0) / 1e6)
        n += steps
    return t


def bench_layer(L: int, batch: int, threads: int):
    """The layer ``taichi-shrink bench`` times: a batch of ``batch`` samples of size L
    (seeds 0, 1, ...) on the team or wavefront kernel of ``threads`` threads, and the
    strain it is held at, 0.8 eps_th: (simulation, strain)."""
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    ps = [Params(L=L, seed=s) for s in range(batch)]
    return Simulation(ps, serial=True, team=threads), 0.8 * ps[0].eps_th


def twin_engine(sim, threads: int, **options):
    """A second engine on ``sim``'s layer, built like its own but for ``options``
    (``stagger``, ``storage``: the Engine constructor's)."""
    from taichi_shrink.engine import Engine

    p = sim.params[0]
    return Engine(sim.model, p.dt, p.integrator, p.tension_only, p.contacts, serial=True, team=threads,
                  **options)


def race(engines: dict, n_beams: int, eps: float, args: argparse.Namespace, L: int) -> dict[str, list[float]]:
    """Load the two ``engines`` like ``taichi-shrink bench`` does (a sudden strain ``eps``
    and 500 steps, so that beams break and cracks are open), time them with
    :func:`time_alternated` (``args``: :func:`alternation_args`), and stop unless they end
    in the same state bit for bit."""
    for e in engines.values():
        e.advance(0, 500, 0.0, eps)
    t = time_alternated(engines, n_beams, eps, args.rounds, args.beam_steps)
    if not same_state(*engines.values()):
        raise SystemExit(f"L = {L}: the two engines' states differ")
    return t


def alternation_args(ap: argparse.ArgumentParser, sizes: str, rounds: int) -> None:
    """The options every benchmark built on :func:`time_alternated` takes."""
    ap.add_argument("--L", default=sizes)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=rounds)
    ap.add_argument("--beam-steps", type=float, default=4e6)


def same_state(a, b) -> bool:
    """Whether two engines hold the same state, bit for bit: positions and broken_at."""
    return np.array_equal(a.get_q(0), b.get_q(0)) and all(
        np.array_equal(x, y, equal_nan=True) for x, y in zip(a.broken(), b.broken()))


def ratio_cells(t: dict[str, list[float]], a: str, b: str) -> str:
    """Table cells of a :func:`time_alternated` result: the median throughput of a and of
    b, the median (quartiles) of the per-round ratio a / b, and in how many rounds a was
    faster."""
    ratio = np.array(t[a]) / np.array(t[b])
    q1, q3 = np.quantile(ratio, [0.25, 0.75])
    return (f"{np.median(t[a]):.1f} | {np.median(t[b]):.1f} | {np.median(ratio):.3f} ({q1:.3f}–{q3:.3f}) | "
            f"{(ratio > 1).sum()} of {ratio.size} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    alternation_args(ap, "80,160,320", 16)
    ap.add_argument("--batch", type=int, default=1, help="samples of size L in one layer (seeds 0, 1, ...)")
    args = ap.parse_args(argv)

    import taichi_shrink
    from taichi_shrink.engine import engine as engine_module

    taichi_shrink.init(threads=args.threads)
    print("| L | wavefront by default | wavefront [M beam-steps/s] | team kernel | "
          "wavefront / team, median (quartiles) | wavefront faster |")
    print("|---:|:---:|---:|---:|---:|---:|")
    for L in (int(x) for x in args.L.split(",")):
        sim, eps = bench_layer(L, args.batch, args.threads)
        default = sim.engine.wave
        # the wavefront engine built as if the layer were large enough for it (stored by
        # levels, its slot ring sized), whatever the threshold says for this size
        factor, engine_module.WAVE_L2_FACTOR = engine_module.WAVE_L2_FACTOR, 0
        try:
            engines = {"wave": twin_engine(sim, args.threads), "team": sim.engine}
        finally:
            engine_module.WAVE_L2_FACTOR = factor
        if not engines["wave"].wave:
            print(f"| {L} | no | (too few blocks for the wavefront) | | | |")
            continue
        engines["team"].wave = False
        t = race(engines, sim.model.n_beams, eps, args, L)
        print(f"| {L} | {'yes' if default else 'no'} | " + ratio_cells(t, "wave", "team"), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
