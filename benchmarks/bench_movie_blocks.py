"""What a live movie adds to a run, measured inside one run: the movie's frames are drawn
and encoded in every other block of ``--block`` frames, and the run's time per step in
the blocks with frames is compared with the blocks around them without.

    python benchmarks/bench_movie_blocks.py [--L 80] [--until 0.05] [--block 10]
                                            [--rounds 2] [--threads 2]

Why: this host's speed drifts by tens of per cent within minutes (and by up to 2x
between two processes started one after the other), more than a movie costs, so runs
with and without a movie in separate processes (``bench_movie.py``) compare poorly. Here
both halves run in the same process, interleaved every few seconds, on the same layer.

The run is ``taichi-shrink run --L 80 --until 0.05`` (the demo's protocol) with a movie
at the default interval (until / 200: frames at strains 0, until/200, ...); the frames
of blocks 0, 2, 4, ... are drawn and encoded as the command line does, those of blocks
1, 3, ... are skipped (the run does not stop there). The wall time from block boundary to
block boundary is divided by the block's time steps. A block with frames is compared
with the mean of its two neighbours without (which cancels a trend, as steps grow
dearer while the layer fragments); the overhead is the median over blocks of that ratio,
minus 1. The encoder's lag (at most the writer's queue of 2 frames, plus what ffmpeg
buffers) moves a little of its work into the next block, so this somewhat underestimates;
ffmpeg's whole CPU time is printed per frame as well (``RUSAGE_CHILDREN``).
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
import json, math, resource, sys, time
args = json.loads(sys.argv[1])
import taichi_shrink
from taichi_shrink.params import Params
from taichi_shrink.simulation import Simulation
from taichi_shrink.viz.movie import LiveOutput
taichi_shrink.init(threads=args["threads"])
sim = Simulation(Params(L=args["L"], until=args["until"]))
every = args["until"] / 200
K = args["block"]
steps = {"n": 0}
f = sim.engine.advance


def counted(n0, count, *a, **k):
    steps["n"] += count
    return f(n0, count, *a, **k)


sim.engine.advance = counted


class Blocks:
    """Frames k = 0..200 in blocks of K; the live output sees the states of the even
    blocks only; every block boundary ends a chunk of steps and is timed."""

    def __init__(self, live):
        self.live, self.k, self.blocks, self.t, self.n = live, 0, [], None, 0

    def _strain(self, k):
        return k * every - 1e-9 * max(k * every, every)

    def next_strain(self):
        if self.k > 200:
            return math.inf
        return self._strain(self.k)

    def update(self, state):
        now = time.perf_counter()
        if self.k % K == 0:                       # a block boundary: close the previous block
            if self.t is not None:
                self.blocks.append((self.k // K - 1, now - self.t, steps["n"] - self.n))
            self.t, self.n = now, steps["n"]
        if (self.k // K) % 2 == 0:                # a block with frames: this frame
            self.live.update(state)
            self.k += 1
        else:                                     # skip to the next block's first frame
            self.k = (self.k // K + 1) * K

    def close(self):
        self.live.close()

    @property
    def n_frames(self):
        return self.live.n_frames


live = LiveOutput(sim.lattices[0], sim.specs[0].eps_th, movie=args["movie"], until=args["until"])
live.prepare()
obs = Blocks(live)
t0 = time.perf_counter()
sim.run(observers=[obs])
wall = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"wall": wall, "frames": live.n_frames, "blocks": obs.blocks,
                  "ffmpeg_cpu": ru.ru_utime + ru.ru_stime}))
'''


def _child(job: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(job)], check=True, capture_output=True,
                         text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout
    return json.loads(out.strip().splitlines()[-1])


def overheads(blocks: list[tuple[int, float, int]]) -> list[float]:
    """Per block with frames (even index) that has both neighbours: its time per step over
    the mean time per step of the two blocks around it, minus 1."""
    per_step = {b: t / n for b, t, n in blocks if n > 0}
    return [per_step[b] / (0.5 * (per_step[b - 1] + per_step[b + 1])) - 1.0
            for b in sorted(per_step) if b % 2 == 0 and b - 1 in per_step and b + 1 in per_step]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--until", type=float, default=0.05)
    ap.add_argument("--block", type=int, default=10, help="frames per block")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    if not 1 <= args.block <= 50:
        ap.error(f"--block {args.block}: allowed 1..50 frames")
    every = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            job = {"L": args.L, "until": args.until, "threads": args.threads, "block": args.block,
                   "movie": str(Path(tmp) / "m.mp4")}
            res = _child(job)
            ov = overheads([tuple(b) for b in res["blocks"]])
            every += ov
            print(f"round {r + 1}: run {res['wall']:6.2f} s, {res['frames']} frames drawn in "
                  f"{len(ov)} compared blocks; overhead per block: median {100 * statistics.median(ov):+.1f} %, "
                  f"range {100 * min(ov):+.1f} .. {100 * max(ov):+.1f} %; "
                  f"ffmpeg CPU {1e3 * res['ffmpeg_cpu'] / max(res['frames'], 1):.1f} ms per frame", flush=True)
    print(f"L = {args.L}, until = {args.until:g}, {args.threads} threads, blocks of {args.block} frames, "
          f"{args.rounds} rounds: a movie at the default interval adds {100 * statistics.median(every):+.1f} % "
          f"(median of {len(every)} blocks; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
