"""Time one frame per rendering mode: an L = 80 layer (6400 polygons, ~19000 beams) at
1024 x 1024 pixels on the CPU backend (the issue's budget: <= 20 ms with 2 threads).

    python benchmarks/bench_render.py [--L 80] [--width 1024] [--threads 2] [--repeats 20]

The state is made up but realistic: a cellular crack network (~9 % of the beams broken,
~45 fragments), small displacements towards the fragments' centres and rotations, beam
strains spread over the whole palette. Each mode is rendered once to compile and warm
up, then ``--repeats`` times; the median and the minimum wall time of
``FrameRenderer.render`` (everything: geometry, kernels, label, the numpy image) are
printed, with the machine's load average, since other processes on the cores skew the
numbers.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from taichi_shrink.bench import describe_machine, machine_info


def crack_state(lattice, rng: np.random.Generator, cell: float = 12.0, eps_th: float = 0.03):
    """A made-up state with a cellular crack network of cells of about ``cell`` [cm]."""
    L = lattice.L
    k = max(2, int((L / cell) ** 2))
    centres = rng.random((k, 2)) * L
    c = lattice.polygon_centroid
    own = np.argmin(((c[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    broken = own[lattice.beam_i] != own[lattice.beam_j]
    free = ~lattice.polygon_boundary
    u = (0.01 * (centres[own] - c) + rng.normal(0, 0.005, c.shape)) * free[:, None]
    phi = rng.normal(0, 0.003, lattice.n_polygons) * free
    beam_strain = np.where(broken, np.nan, rng.uniform(-0.1, 1.0, lattice.n_beams) * eps_th)
    return dict(displacement=u, rotation=phi, broken=broken, beam_strain=beam_strain,
                strain=0.02, broken_fraction=float(broken.mean()))


def crack_layer(L: int, threads: int, arch: str = "cpu"):
    """Taichi started (``arch``, ``threads``), the benchmarks' layer of size L (a = 0.8,
    seed 1) and its made-up :func:`crack_state`: (lattice, state)."""
    import taichi_shrink
    from taichi_shrink.lattice import build_lattice
    from taichi_shrink.params import Params

    taichi_shrink.init(arch=arch, threads=threads)
    lattice = build_lattice(Params(L=L, a=0.8, seed=1))
    return lattice, crack_state(lattice, np.random.default_rng(0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--method", default="bands", choices=("bands", "atomic"))
    ap.add_argument("--modes", default="strain,cracks,fragments,lattice")
    args = ap.parse_args(argv)

    from taichi_shrink.viz.frames import FrameRenderer

    lattice, state = crack_layer(args.L, args.threads, args.arch)
    renderer = FrameRenderer(lattice, 0.03, width=args.width)
    renderer.raster.method = args.method
    print(f"L = {args.L}: {lattice.n_polygons} polygons, {lattice.n_beams} beams, "
          f"{100 * state['broken_fraction']:.1f} % broken; {args.width} x {args.width} pixels, "
          f"arch {args.arch}, {args.threads} threads, method {args.method}, "
          f"load average {os.getloadavg()[0]:.2f} on {describe_machine(machine_info())}")
    for mode in args.modes.split(","):
        renderer.render(mode, **state)                  # compile + warm up
        renderer.render(mode, **state)
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            renderer.render(mode, **state)
            times.append(time.perf_counter() - t0)
        t = np.array(times) * 1e3
        print(f"  {mode:10s} median {np.median(t):6.2f} ms   min {t.min():6.2f} ms   "
              f"({args.repeats} frames)")
    print(f"load average afterwards {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
