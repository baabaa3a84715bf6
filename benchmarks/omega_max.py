"""The highest angular frequency of the lattice, exact and bounded: what limits the time step.

The exact omega_max solves K v = omega^2 M v on the free polygons, K being the linearised
stiffness of the intact network and the substrate at zero strain, assembled in plain
numpy/scipy by the tests' reference (``tests/reference.py``: beam stiffness matrices of
the Timoshenko beam, rotated to each beam's chord), M = diag(m, m, J). ``Model.omega_max``
is the Gershgorin bound the simulation checks the time step against. Gear's fifth-order
predictor-corrector needs omega_max dt <~ 0.2-0.3 (MODEL.md §5).

    python benchmarks/omega_max.py --L 40,80 --seeds 0,1 --dts 2e-6,4e-6
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import reference as ref  # noqa: E402

from taichi_shrink.engine.model import SampleSpec, assemble  # noqa: E402
from taichi_shrink.lattice import build_lattice, draw_thresholds  # noqa: E402
from taichi_shrink.params import Params  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--L", default="40,80", help="lattice sizes, comma-separated")
    ap.add_argument("--seeds", default="0,1", help="lattice seeds, comma-separated")
    ap.add_argument("--dts", default="2e-6,4e-6", help="time steps [s], comma-separated")
    args = ap.parse_args()
    dts = [float(x) for x in args.dts.split(",")]
    print("| L | seed | omega_max exact [rad/s] | Gershgorin bound [rad/s] | "
          + " | ".join(f"omega dt at {dt:g} s (exact, bound)" for dt in dts) + " |")
    print("|---" * (4 + len(dts)) + "|")
    for L in (int(x) for x in args.L.split(",")):
        for seed in (int(x) for x in args.seeds.split(",")):
            p = Params(L=L, seed=seed)
            lat = build_lattice(p)
            w, _ = ref.stiffest_mode(ref.RefLayer.from_lattice(lat, p))
            eps_th, theta_th = draw_thresholds(lat.n_beams, p)
            bound = assemble([SampleSpec(p, lat, eps_th, theta_th)]).omega_max()
            cells = [f"{w * dt:.3f}, {bound * dt:.3f}" for dt in dts]
            print(f"| {L} | {seed} | {w:.4g} | {bound:.4g} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
