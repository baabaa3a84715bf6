"""What a live movie adds to a run: the same run with and without ``--movie``, alternated
in rounds (this host's speed drifts by tens of per cent within minutes, so only
interleaved timings compare), with the time of every part a frame costs.

    python benchmarks/bench_movie.py [--L 80] [--until 0.05] [--rounds 2] [--threads 2]
                                     [--variants none,render,movie[,cut,pause]]
                                     [--out FILE.md]

One child process per timing, the variants in turn within each round:

- ``none``: the plain run (``taichi-shrink run --L 80 --until 0.05``: the demo's protocol);
- ``render``: frames drawn at the default interval (until / 200, 201 frames) and dropped,
  no encoder;
- ``movie``: frames drawn and encoded (the run's ``--movie``);
- ``cut``: the run stops at every frame's strain and reads the state, draws nothing (what
  stopping for a frame costs by itself);
- ``pause``: like ``cut``, then sleeps 20 ms, about a frame's drawing, with the cores idle
  (what a pause costs the time steps that follow it).

Each child times ``Simulation.run`` (the renderer is built and compiled before, as the
command line does) and, inside it, the time steps (``Engine.advance``), the state read
for each frame (``sample_state``), the drawing (``FrameRenderer.render``) and the hand-over
to the encoder (``MovieWriter.append``). Printed: every timing, then per variant the
median run time, its overhead over ``none`` and the parts per frame; the stepping
slowdown is the time steps' extra time with frames: the encoder's CPU taken from the
steps, and whatever the host's speed drifted by between the processes (often more than
a movie costs: ``bench_movie_blocks.py`` measures inside one run instead).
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
import json, sys, time
args = json.loads(sys.argv[1])
import taichi_shrink
from taichi_shrink.params import Params
from taichi_shrink.simulation import Simulation
from taichi_shrink.viz.movie import LiveOutput
taichi_shrink.init(threads=args["threads"])
sim = Simulation(Params(L=args["L"], until=args["until"]))
t = {"advance": 0.0, "sample": 0.0, "render": 0.0, "append": 0.0}

def timed(name, f):
    def g(*a, **k):
        t0 = time.perf_counter()
        out = f(*a, **k)
        t[name] += time.perf_counter() - t0
        return out
    return g

sim.engine.advance = timed("advance", sim.engine.advance)
observers = []


class Stub:
    """Wants the states of the movie's frames and draws nothing ("cut"), or sleeps for
    as long as a frame is drawn ("pause")."""
    def __init__(self, every, until, pause):
        self.every, self.until, self.pause, self.k, self.n_frames = every, until, pause, 0, 0

    def next_strain(self):
        s = self.k * self.every
        return s - 1e-9 * max(s, self.every) if s <= self.until * (1 + 1e-9) else float("inf")

    def update(self, state):
        self.k, self.n_frames = self.k + 1, self.n_frames + 1
        if self.pause:
            time.sleep(self.pause)

    def close(self):
        pass


if args["variant"] in ("cut", "pause"):
    sim.sample_state = timed("sample", sim.sample_state)
    observers.append(Stub(args["until"] / 200, args["until"], 0.02 if args["variant"] == "pause" else 0.0))
elif args["variant"] != "none":
    live = LiveOutput(sim.lattices[0], sim.specs[0].eps_th, movie=args["movie"], until=args["until"])
    live.prepare()
    renderer = live._get_renderer()
    renderer.render = timed("render", renderer.render)
    writer = live._writer
    if args["variant"] == "render":
        def drop(frame, *a, **kw):
            writer.n_frames += 1
        writer.append = drop
    writer.append = timed("append", writer.append)
    sim.sample_state = timed("sample", sim.sample_state)
    observers.append(live)
t0 = time.perf_counter()
sim.run(observers=observers)
wall = time.perf_counter() - t0
print(json.dumps({"wall": wall, "frames": observers[0].n_frames if observers else 0, **t}))
'''


def _child(job: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(job)], check=True, capture_output=True,
                         text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--until", type=float, default=0.05)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variants", default="none,render,movie")
    ap.add_argument("--out", help="also write the summary table (markdown) here")
    args = ap.parse_args(argv)
    variants = args.variants.split(",")
    if "none" not in variants:
        ap.error("--variants must include none (the baseline)")
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for v in variants:
                job = {"variant": v, "L": args.L, "until": args.until, "threads": args.threads,
                       "movie": str(Path(tmp) / "m.mp4")}
                res = _child(job)
                runs[v].append(res)
                print(f"round {r + 1}: {v:7s} run {res['wall']:6.2f} s, steps {res['advance']:6.2f} s, "
                      f"{res['frames']} frames", flush=True)
    base = statistics.median(x["wall"] for x in runs["none"])
    base_steps = statistics.median(x["advance"] for x in runs["none"])
    lines = [f"L = {args.L}, until = {args.until:g}, {args.threads} threads, {args.rounds} rounds "
             f"(medians); load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", "",
             "| variant | run [s] | overhead | frames | steps [s] | per frame: steps slower [ms] "
             "| state [ms] | drawing [ms] | to encoder [ms] |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for v in variants:
        med = {k: statistics.median(x[k] for x in runs[v]) for k in runs[v][0]}
        n = max(med["frames"], 1)
        if v == "none":
            lines.append(f"| {v} | {med['wall']:.2f} | | 0 | {med['advance']:.2f} | | | | |")
            continue
        lines.append(f"| {v} | {med['wall']:.2f} | {100 * (med['wall'] / base - 1):+.0f} % | {med['frames']:.0f} "
                     f"| {med['advance']:.2f} | {1e3 * (med['advance'] - base_steps) / n:.1f} "
                     f"| {1e3 * med['sample'] / n:.1f} | {1e3 * med['render'] / n:.1f} "
                     f"| {1e3 * med['append'] / n:.1f} |")
    text = "\n".join(lines)
    print()
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
