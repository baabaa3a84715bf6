"""Cost per step against layer size, measured side by side: ``taichi-shrink bench`` for
each L in turn, repeated in rounds (so that a slow spell of the shared machine hits every
size alike), with the median beam-steps/s per size and its ratio to the mean of the
medians.

    python benchmarks/bench_scaling.py [--sizes 20,40,80,160,320] [--rounds 3] [--threads 2]
    python benchmarks/bench_scaling.py --in-process [--rounds 12] [--precision f64|f32]
                                       [--strain-ratio 0.8] [--no-contacts] [--exact-criterion]

``--in-process``: all the sizes in one process instead, each layer loaded as ``bench``
loads it (a sudden strain of 0.8 eps_th and 500 steps), and their launches alternated
(about ``--beam-steps`` beam-steps each, in whole sweeps of the wavefront kernel and at
least four of them, the order reversed every round), so that the
machine's drift, which moves one size's separate runs by tens of per cent, hits all
sizes within seconds of each other; prints each size's median and the median and
quartiles of its per-round ratio to the fastest size's, and on two threads or more the
round trip between two threads (:func:`taichi_shrink.engine.latency.round_trip_ns`)
before the rounds and after each, with every round's rates: a small layer's rate on two
threads moves with the round trip, which the host of a virtual machine changes when it
moves its CPUs. ``--strain-ratio`` sets the sudden strain in units of eps_th (0.3: the
layer stays elastic, no beam breaks, so no contact is ever tested), ``--no-contacts``
builds the layers without contacts (MODEL §3): what a size's rate owes to the broken
beams' contacts, and to the breaking; ``--exact-criterion`` judges every intact beam at
every step instead of skipping those that surely hold (``Engine.exact_criterion``: the
same breaks, more work).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def bench(L: int, threads: int) -> float:
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        subprocess.run([sys.executable, "-m", "taichi_shrink.cli", "bench", "--L", str(L),
                        "--threads", str(threads), "--json", f.name], check=True, capture_output=True)
        return json.loads(Path(f.name).read_text())["beam_steps_per_s"]


def in_process(sizes: list[int], threads: int, rounds: int, beam_steps: float,
               precision: str = "f64", strain_ratio: float = 0.8, contacts: bool = True,
               exact: bool = False) -> None:
    import numpy as np
    import taichi as ti

    import taichi_shrink
    from taichi_shrink.engine.latency import round_trip_ns
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    taichi_shrink.init(threads=threads, precision=precision)
    sims = {}
    for L in sizes:
        p = Params(L=L, seed=0, precision=precision, contacts=contacts)
        sim = Simulation([p], serial=True, team=threads)
        eps = strain_ratio * p.eps_th
        sim.engine.advance(0, 500, 0.0, eps)
        sim.engine.exact_criterion = exact
        # whole sweeps of the wavefront kernel's depth: in a partial last sweep the threads
        # of its missing steps wait (a run's chunks are check_every = 200 steps, 25 sweeps)
        depth = sim.engine.wave_depth
        steps = max(4 * depth, int(beam_steps / sim.model.n_beams) // depth * depth)
        sims[L] = [sim, 500, eps, steps]
    rates: dict[int, list[float]] = {L: [] for L in sizes}
    trips = [round_trip_ns()]
    for r in range(rounds):
        for L in (sizes if r % 2 == 0 else sizes[::-1]):
            sim, n, eps, steps = sims[L]
            ti.sync()
            t0 = time.perf_counter()
            sim.engine.advance(n, steps, 0.0, eps)
            ti.sync()
            rates[L].append(sim.model.n_beams * steps / (time.perf_counter() - t0))
            sims[L][1] = n + steps
        trips.append(round_trip_ns())
    broken = {L: int(sims[L][0].engine.total_broken()) for L in sizes}
    print(f"sudden strain {strain_ratio:g} eps_th, contacts {'on' if contacts else 'off'}"
          + (", every intact beam judged at every step" if exact else "") + "; broken beams at the "
          "end: " + ", ".join(f"L = {L}: {100 * broken[L] / sims[L][0].model.n_beams:.1f} %" for L in sizes))
    med = {L: float(np.median(v)) for L, v in rates.items()}
    top = max(med, key=med.get)
    print(f"| L | kernel | median (M beam-steps/s) | per-round ratio to L = {top}: median (quartiles) |")
    print("|---|---|---|---|")
    for L in sizes:
        ratio = np.array(rates[L]) / np.array(rates[top])
        q1, q3 = np.quantile(ratio, [0.25, 0.75])
        kernel = "wavefront" if sims[L][0].engine.wave else "team"
        print(f"| {L} | {kernel} | {med[L] / 1e6:.1f} | {np.median(ratio):.3f} ({q1:.3f}–{q3:.3f}) |")
    print(f"\nfastest / slowest median: {max(med.values()) / min(med.values()):.2f}")
    if trips[0] is not None:
        print("two threads' round trip before the rounds and after each [ns] (engine/latency.py): "
              + ", ".join("—" if t is None else f"{t:.0f}" for t in trips))
        print("per round, L = " + ", ".join(str(L) for L in sizes) + " [M beam-steps/s]: "
              + "; ".join(", ".join(f"{rates[L][r] / 1e6:.1f}" for L in sizes) for r in range(rounds)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="20,40,80,160,320")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--in-process", action="store_true", help="all sizes in one process, launches alternated")
    ap.add_argument("--beam-steps", type=float, default=4e6, help="--in-process: beam-steps per launch")
    ap.add_argument("--precision", choices=("f64", "f32"), default="f64", help="--in-process: precision")
    ap.add_argument("--strain-ratio", type=float, default=0.8,
                    help="--in-process: the sudden strain [eps_th] (0.3: elastic, no breaks)")
    ap.add_argument("--no-contacts", action="store_true", help="--in-process: layers without contacts")
    ap.add_argument("--exact-criterion", action="store_true",
                    help="--in-process: judge every intact beam at every step (no skipped checks)")
    args = ap.parse_args(argv)
    if not args.in_process and (args.strain_ratio != 0.8 or args.no_contacts or args.exact_criterion):
        ap.error("--strain-ratio, --no-contacts and --exact-criterion go with --in-process")
    sizes = [int(x) for x in args.sizes.split(",")]
    from taichi_shrink.bench import describe_machine, machine_info
    if args.in_process:
        in_process(sizes, args.threads, args.rounds, args.beam_steps, args.precision, args.strain_ratio,
                   not args.no_contacts, args.exact_criterion)
        print(f"on {describe_machine(machine_info())}")
        return 0
    runs: dict[int, list[float]] = {L: [] for L in sizes}
    for r in range(args.rounds):
        for L in sizes:
            runs[L].append(bench(L, args.threads))
            print(f"round {r + 1}: L = {L}: {runs[L][-1] / 1e6:.1f} M beam-steps/s", flush=True)
    med = {L: statistics.median(v) for L, v in runs.items()}
    mean = statistics.fmean(med.values())
    print(f"\n| L | runs (M beam-steps/s) | median | median / mean of medians |")
    print("|---|---|---|---|")
    for L in sizes:
        print(f"| {L} | {', '.join(f'{x / 1e6:.1f}' for x in runs[L])} | {med[L] / 1e6:.1f} | {med[L] / mean:.2f} |")
    print(f"\nfastest / slowest median: {max(med.values()) / min(med.values()):.2f}")
    print(f"on {describe_machine(machine_info())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
