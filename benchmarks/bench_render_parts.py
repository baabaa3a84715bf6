"""Where the time of a strain frame goes, and rasterizer changes timed against a base
revision, in one process: an L = 80 layer (6400 polygons, ~19000 beams) drawn at
1024 x 1024 pixels with a made-up crack network (``bench_render.crack_state``).

    python benchmarks/bench_render_parts.py [--against REV] [--threads 2] [--rounds 20]

Parts, each timed by ``Rasterizer.render`` into preallocated RGB and yuv420p arrays (the
movie's path), the per-frame inputs already set:

- ``resolve``: no polygons and no segments, only the pass that turns the buffers into RGB
  and yuv420p (and clears them); ``resolve-rgb``: the same without the yuv420p planes (a
  still's path);
- ``polygons``: the polygon fill and the resolve; ``segments``: the beams' lines and the
  resolve; ``both``: the whole drawing kernel; ``both-rgb``: the same without the planes;
- ``frame``: ``FrameRenderer.render`` from the state: the palette in numpy, the kernels that
  place the polygons and segments and bin them into bands, the drawing, the label (a new
  strain in it each time, as at every frame of a movie).

With ``--against REV`` the rasterizer module (``taichi_shrink/viz/raster.py``) of git
revision REV is loaded beside the working tree's, as a second module of the same package,
and the two renderers alternate frame by frame: this host's speed drifts by tens of per
cent within minutes, and alternating in one process is what resolves a change of a few per
cent (separate processes do not). The pixels of the two are compared first. REV's module
must fit the working tree's other modules (``viz.yuv``, ``errors``).

Prints, per part, the median over the rounds and the minimum [ms]; with ``--against``, the
ratio of the medians (working tree / REV) and in how many rounds the working tree was faster.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from taichi_shrink.bench import describe_machine, machine_info

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[1]

#: part -> (draw the polygons, draw the segments, write the yuv420p planes)
PARTS = {"resolve-rgb": (False, False, False), "resolve": (False, False, True),
         "polygons": (True, False, True), "segments": (False, True, True), "both": (True, True, True),
         "both-rgb": (True, True, False)}


def load_revision(rev: str, where: Path):
    """REV's ``taichi_shrink/viz/raster.py`` as the module ``taichi_shrink.viz._raster_rev``
    (its relative imports resolve to the working tree's package)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:taichi_shrink/viz/raster.py"],
                         check=True, capture_output=True, text=True).stdout
    path = where / "raster_rev.py"        # Taichi reads kernel source from this file
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("taichi_shrink.viz._raster_rev", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", metavar="REV", help="git revision whose rasterizer to time against")
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=20)
    args = ap.parse_args(argv)

    import taichi_shrink.viz.frames as frames
    from bench_render import crack_layer
    from taichi_shrink.viz.yuv import yuv420p_size

    lattice, state = crack_layer(args.L, args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        names = ["working tree"]
        classes = [frames.Rasterizer]
        if args.against:
            names.append(args.against)
            classes.append(load_revision(args.against, Path(tmp)).Rasterizer)
        renderers = []
        for cls in classes:
            frames.Rasterizer = cls             # FrameRenderer builds its rasterizer from this name
            renderers.append(frames.FrameRenderer(lattice, 0.03, width=args.width))
        frames.Rasterizer = classes[0]
        h, w = renderers[0].height, renderers[0].width
        out = np.empty((h, w, 3), np.uint8)
        yuv = np.empty(yuv420p_size(h, w), np.uint8)
        print(f"L = {args.L}: {lattice.n_polygons} polygons, {lattice.n_beams} beams, "
              f"{100 * state['broken_fraction']:.1f} % broken; {w} x {h} pixels, {args.threads} threads, "
              f"load average {os.getloadavg()[0]:.2f} on {describe_machine(machine_info())}")
        shown = []
        for r in renderers:                     # compile, warm up, compare
            img = r.render("strain", **state)
            r.render("strain", yuv=yuv, **state)
            shown.append((img.copy(), yuv.copy()))
        if len(renderers) == 2:
            (a, ya), (b, yb) = shown
            print(f"pixels differing from {args.against}: {int((a != b).any(-1).sum())} of {h * w}; "
                  f"yuv420p bytes differing: {int((ya != yb).sum())}")
        n_segments = [r.raster.n_segments for r in renderers]

        def draw_part(k: int, polygons: bool, segments: bool, planes: bool) -> None:
            raster = renderers[k].raster
            raster._draw_polygons = polygons
            raster.n_segments = n_segments[k] if segments else 0
            raster.render(0xFFFFFF, out, yuv if planes else None)

        times = {p: [[] for _ in renderers] for p in [*PARTS, "frame"]}
        for k in range(len(renderers)):
            for flags in PARTS.values():
                draw_part(k, *flags)
        for i in range(args.rounds):
            for part, flags in PARTS.items():
                for k in range(len(renderers)):
                    t0 = time.perf_counter()
                    draw_part(k, *flags)
                    times[part][k].append(time.perf_counter() - t0)
            for k, r in enumerate(renderers):
                r.raster._draw_polygons = True      # render() sets the segments again
                # a label never drawn before, as at every frame of a movie
                frame_state = {**state, "strain": state["strain"] + (i * len(renderers) + k + 1) * 1e-5}
                t0 = time.perf_counter()
                r.render("strain", yuv=yuv, **frame_state)
                times["frame"][k].append(time.perf_counter() - t0)
        for r in renderers:
            r.close()
    print(f"{'part':11s}" + "".join(f"  {n[:18]:>18s} median / min" for n in names)
          + ("   ratio  faster" if len(names) == 2 else ""))
    for part, per in times.items():
        t = [np.array(v) * 1e3 for v in per]
        line = f"{part:11s}" + "".join(f"  {np.median(v):18.2f} / {v.min():5.2f}" for v in t)
        if len(t) == 2:
            line += f"   {np.median(t[0]) / np.median(t[1]):5.3f}  {int((t[0] < t[1]).sum())}/{len(t[0])}"
        print(line)
    print(f"load average afterwards {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
