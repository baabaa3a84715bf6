"""What the movie encoder costs per frame: real 1024^2 strain frames of an L = 80 layer
piped to ffmpeg with the movie writer's own command line, as yuv420p planes (what
:class:`~taichi_shrink.viz.movie.MovieWriter` pipes: the rasterizer computes them while it
resolves the frame) against rgb24 (ffmpeg converts), alternated in rounds.

    python benchmarks/bench_encoder.py [--L 80] [--frames 60] [--rounds 3] [--threads 2] [--variants]

The frames are strain frames of a made-up state (``bench_render.crack_state``) whose
displacements and beam strains grow from frame to frame, as in a movie. Each encoding is
timed by the CPU time of the ffmpeg process (user + system, from ``RUSAGE_CHILDREN``),
which during a run is taken from the simulation's cores, by its wall time, and by the
bytes piped per frame. Printed: every round, the medians and the ratio yuv420p / rgb24.

``--variants`` times other encoders and settings on the same yuv420p frames instead, in
rounds: the writer's own command line; the same with one frame repeated (what x264 costs
where nothing changes from frame to frame); x264 at a constant QP of 30 (lower quality);
OpenH264 (``libopenh264``, 8 Mb/s); and ffmpeg reading the frames without encoding them
(``rawvideo`` to ``null``). Printed with each: the bytes written per frame.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def encode(cmd: list[str], frames: list[np.ndarray]) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of one ffmpeg process encoding ``frames``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
    for f in frames:
        proc.stdin.write(memoryview(f).cast("B"))
    proc.stdin.close()
    if proc.wait() != 0:
        raise RuntimeError(f"ffmpeg failed: {' '.join(cmd)}")
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, wall


def variants(writer, h: int, w: int, frames: list[np.ndarray], rounds: int) -> int:
    """ffmpeg's CPU per frame for other encoders and settings on the same yuv420p frames."""
    n = len(frames)
    with tempfile.TemporaryDirectory() as tmp:
        base = writer.ffmpeg_command(h, w, Path(tmp) / "writer.mp4", "yuv420p")
        cut = base.index("-an") + 1
        head, codec = base[:cut], base[cut:-3]             # raw yuv420p on a pipe; the writer's encoder

        def out(name: str, *codec: str) -> tuple[list[str], Path]:
            path = Path(tmp) / f"{name}.mp4"
            return head + list(codec) + ["-f", "mp4", str(path)], path

        cases = {
            "writer": (*out("writer", *codec), frames),
            "writer, one frame repeated": (*out("repeated", *codec), [frames[n // 2]] * n),
            "x264 ultrafast, QP 30": (*out("qp30", "-c:v", "libx264", "-preset", "ultrafast", "-qp", "30",
                                           "-threads", "1"), frames),
            "OpenH264, 8 Mb/s": (*out("openh264", "-c:v", "libopenh264", "-b:v", "8M", "-threads", "1"), frames),
            "read only (rawvideo to null)": (head + ["-c:v", "rawvideo", "-f", "null", "-"], None, frames),
        }
        times: dict[str, list[float]] = {k: [] for k in cases}
        sizes: dict[str, float] = {}
        for r in range(rounds):
            for name, (cmd, made, fr) in cases.items():
                try:
                    cpu, _ = encode(cmd, fr)
                except RuntimeError:
                    print(f"round {r + 1}: {name}: ffmpeg failed (encoder not in this build?)")
                    continue
                times[name].append(cpu)
                if made is not None:
                    sizes[name] = made.stat().st_size / n
                print(f"round {r + 1}: {name:30s} ffmpeg CPU {1e3 * cpu / n:6.2f} ms per frame")
    for name, t in times.items():
        if t:
            size = f", {sizes[name] / 1e3:7.1f} kB per frame" if name in sizes else ""
            print(f"median {name:30s}: ffmpeg CPU {1e3 * statistics.median(t) / n:6.2f} ms per frame{size}")
    from taichi_shrink.bench import describe_machine, machine_info
    print(f"on {describe_machine(machine_info())}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variants", action="store_true", help="other encoders and settings, see above")
    args = ap.parse_args(argv)

    from bench_render import crack_layer
    from taichi_shrink.viz.frames import FrameRenderer
    from taichi_shrink.viz.movie import MovieWriter
    from taichi_shrink.viz.yuv import yuv420p_size

    lattice, state = crack_layer(args.L, args.threads)
    renderer = FrameRenderer(lattice, 0.03)
    rgb, yuv = [], []
    for k in range(args.frames):
        s = (k + 1) / args.frames
        planes = np.empty(yuv420p_size(renderer.height, renderer.width), dtype=np.uint8)
        rgb.append(renderer.render("strain", displacement=s * state["displacement"],
                                   rotation=s * state["rotation"], broken=state["broken"],
                                   beam_strain=s * state["beam_strain"], strain=s * 0.02,
                                   broken_fraction=state["broken_fraction"], yuv=planes))
        yuv.append(planes)
    h, w = renderer.height, renderer.width
    print(f"L = {args.L}: {args.frames} strain frames of {w} x {h} pixels; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    writer = MovieWriter(Path(tempfile.gettempdir()) / "bench_encoder.mp4")
    if args.variants:
        return variants(writer, h, w, yuv, args.rounds)
    times: dict[str, list[tuple[float, float]]] = {"rgb24": [], "yuv420p": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for piped, frames in (("rgb24", rgb), ("yuv420p", yuv)):
                cpu, wall = encode(writer.ffmpeg_command(h, w, Path(tmp) / f"{piped}.mp4", piped), frames)
                times[piped].append((cpu, wall))
                print(f"round {r + 1}: {piped:8s} ffmpeg CPU {1e3 * cpu / args.frames:6.2f} ms per frame, "
                      f"wall {1e3 * wall / args.frames:6.2f} ms per frame, "
                      f"{frames[0].nbytes / 1e6:.2f} MB piped per frame")
    med = {k: (statistics.median(c for c, _ in v) / args.frames * 1e3,
               statistics.median(t for _, t in v) / args.frames * 1e3) for k, v in times.items()}
    for k, (c, t) in med.items():
        print(f"median {k:8s}: ffmpeg CPU {c:6.2f} ms per frame, wall {t:6.2f} ms per frame")
    print(f"yuv420p / rgb24: CPU {med['yuv420p'][0] / med['rgb24'][0]:.3f}, "
          f"wall {med['yuv420p'][1] / med['rgb24'][1]:.3f}")
    print(f"load average afterwards {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
