"""What a live movie adds to a run, measured inside one run: the movie's frames are drawn
and encoded in every other block of ``--block`` frames, and the run's time per step in
the blocks with frames is compared with the blocks around them without.

    python benchmarks/bench_movie_blocks.py [--L 80] [--until 0.05] [--block 10]
                                            [--rounds 2] [--threads 2] [--parts]
                                            [--width PIXELS]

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

With ``--parts`` the blocks cycle through four variants instead of two: no frames; both,
as the command line does (the frames are kept); the frames of that block encoded again
(``encode``: real frames, one strain step apart, as x264 sees them in a movie, but not
drawn); frames drawn but not encoded (``render``). Each block with frames is compared
with the two blocks without frames around it (linearly interpolated), which splits a
frame's cost into its drawing and its encoding.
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

from taichi_shrink.bench import describe_machine, machine_info

ROOT = Path(__file__).resolve().parent.parent

_CHILD = r'''
import json, math, resource, sys, time
args = json.loads(sys.argv[1])
import numpy as np
import taichi_shrink
from taichi_shrink.params import Params
from taichi_shrink.simulation import Simulation
from taichi_shrink.viz.movie import LiveOutput
from taichi_shrink.viz.yuv import yuv420p_size
taichi_shrink.init(threads=args["threads"])
sim = Simulation(Params(L=args["L"], until=args["until"]))
every = args["until"] / 200
K = args["block"]
VARIANTS = args["variants"]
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
        v = VARIANTS[(self.k // K) % len(VARIANTS)]
        if v == "none":                           # skip to the next block's first frame
            self.k = (self.k // K + 1) * K
            return
        if v == "both" and len(VARIANTS) == 2:    # a block with frames: this frame
            self.live.update(state)
        elif v == "both":                         # the same, keeping the frame for "encode"
            if self.k % K == 0:
                self.kept = []
            R = self.live._get_renderer()
            planes = np.empty(yuv420p_size(R.height, R.width), dtype=np.uint8)
            frame = self.render(state, planes)
            self.live._writer.append(frame, planes)
            self.kept.append((frame, planes))
        elif v == "render":
            R = self.live._get_renderer()
            self.render(state, np.empty(yuv420p_size(R.height, R.width), dtype=np.uint8))
        else:                                     # "encode": the last "both" block's frames again
            frame, planes = self.kept[(self.k % K) % len(self.kept)]
            self.live._writer.append(frame, planes)
        self.k += 1

    def render(self, state, planes):
        return self.live._get_renderer().render(
            self.live.mode, yuv=planes, displacement=state.displacement, rotation=state.rotation,
            broken=state.broken, beam_strain=state.beam_strain, strain=state.strain,
            broken_fraction=state.broken_fraction)

    def close(self):
        self.live.close()

    @property
    def n_frames(self):
        return self.live.n_frames


live = LiveOutput(sim.lattices[0], sim.specs[0].eps_th, movie=args["movie"], until=args["until"],
                  width=args["width"])
live.prepare()
obs = Blocks(live)
if VARIANTS[0] == "none":                        # the first frame, before the run: starts ffmpeg
    live.update(sim.sample_state(0))
    obs.k = 1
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


#: the blocks' variants, cycled: frames drawn and encoded, and none; with --parts also
#: drawn only and encoded only
VARIANTS = ("both", "none")
PARTS = ("none", "both", "encode", "render")


def overheads(blocks: list[tuple[int, float, int]], variants=VARIANTS) -> dict[str, list[float]]:
    """Per variant with frames, per block of it between two blocks without frames: its
    time per step over the time per step of those two, interpolated linearly to it
    (with two variants, their mean), minus 1."""
    per_step = {b: t / n for b, t, n in blocks if n > 0}
    nones = [b for b in sorted(per_step) if variants[b % len(variants)] == "none"]
    out = {v: [] for v in variants if v != "none"}
    for b in sorted(per_step):
        v = variants[b % len(variants)]
        lo = [x for x in nones if x < b]
        hi = [x for x in nones if x > b]
        if v == "none" or not lo or not hi or b - lo[-1] >= len(variants) or hi[0] - b >= len(variants):
            continue
        lo, hi = lo[-1], hi[0]
        ref = per_step[lo] + (per_step[hi] - per_step[lo]) * (b - lo) / (hi - lo)
        out[v].append(per_step[b] / ref - 1.0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--until", type=float, default=0.05)
    ap.add_argument("--block", type=int, default=10, help="frames per block")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--width", type=int, default=None,
                    help="frame width [pixels] (default: the run's, ~10 px per lattice unit: 1024 at L = 80)")
    ap.add_argument("--parts", action="store_true",
                    help="also blocks of frames drawn only and of a fixed frame encoded only")
    args = ap.parse_args(argv)
    variants = PARTS if args.parts else VARIANTS
    if not 1 <= args.block <= 50:
        ap.error(f"--block {args.block}: allowed 1..50 frames")
    every = {v: [] for v in variants if v != "none"}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            job = {"L": args.L, "until": args.until, "threads": args.threads, "block": args.block,
                   "movie": str(Path(tmp) / "m.mp4"), "variants": list(variants), "width": args.width}
            res = _child(job)
            ovs = overheads([tuple(b) for b in res["blocks"]], variants)
            parts = []
            for v, ov in ovs.items():
                every[v] += ov
                parts.append(f"{v}: median {100 * statistics.median(ov):+.1f} %, range {100 * min(ov):+.1f} .. "
                             f"{100 * max(ov):+.1f} % ({len(ov)} blocks)")
            print(f"round {r + 1}: run {res['wall']:6.2f} s, {res['frames']} frames encoded; overhead per block, "
                  + "; ".join(parts) + f"; ffmpeg CPU {1e3 * res['ffmpeg_cpu'] / max(res['frames'], 1):.1f} ms "
                  f"per frame encoded", flush=True)
    head = (f"L = {args.L}, until = {args.until:g}, {args.threads} threads, blocks of {args.block} frames, "
            f"{args.rounds} rounds" + (f", frames {args.width} pixels wide" if args.width else ""))
    if args.parts:
        print(head + ": per frame at the default interval, " + ", ".join(
            f"{v} {100 * statistics.median(ov):+.1f} %" for v, ov in every.items())
            + f" (medians of {', '.join(str(len(ov)) for ov in every.values())} blocks; load average "
            f"{os.getloadavg()[0]:.2f} on {describe_machine(machine_info())})")
    else:
        ov = every["both"]
        print(head + f": a movie at the default interval adds {100 * statistics.median(ov):+.1f} % "
              f"(median of {len(ov)} blocks; load average {os.getloadavg()[0]:.2f} on {describe_machine(machine_info())})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
