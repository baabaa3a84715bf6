"""``taichi-shrink render``: a picture of a stored run, from the run file alone.

    taichi-shrink render RUN.h5 --at 0.02 --mode fragments --out F.png [--width W] [--colorbar]

Modes ``fragments``, ``cracks`` and ``lattice`` need only the lattice and ``beams/broken_at``
(a beam is broken at strain ``at`` when ``broken_at <= at``); mode ``strain`` needs the state
(displacements, rotations, beam strains) stored in the run file's snapshots at that strain.
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

import numpy as np

from ..errors import InputFileError, ParameterError
from ..lattice import Lattice, voronoi_lattice
from ..runfile import RunData, check_writable

__all__ = ["add_render_arguments", "cmd_render", "lattice_from_run", "parse_strains",
           "SNAPSHOT_TOLERANCE"]

log = logging.getLogger(__name__)

#: a stored snapshot matches --at when their strains differ by at most this, or by at
#: most the strain increment of one time step (a snapshot is taken at the first step
#: whose strain reaches the requested one)
SNAPSHOT_TOLERANCE = 1e-9


def _step_increment(params: dict) -> float:
    """Largest strain increment of one time step (or one relax step) of a run [-]."""
    if params.get("protocol") == "relax":
        return float(params.get("relax_step", 0.0))
    return (float(params.get("strain_rate", 0.0)) * float(params.get("dt", 0.0))
            * max(1.0, float(params.get("elastic_speedup", 1.0))))


def parse_strains(text: str, name: str = "snapshot-at") -> tuple[float, ...]:
    """``"0.01,0.02"`` -> (0.01, 0.02); ParameterError naming ``name`` on bad input."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            v = float(part)
        except ValueError:
            raise ParameterError(f"parameter '{name}' = {text!r}: {part!r} is not a number; give "
                                 f"comma-separated strains such as 0.01,0.02") from None
        if not math.isfinite(v) or v < 0:
            raise ParameterError(f"parameter '{name}' = {text!r}: {part!r} is not allowed; strains are >= 0")
        out.append(v)
    return tuple(out)


def add_render_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the arguments of ``taichi-shrink render`` to ``parser`` (a subcommand's parser)."""
    from .frames import MODES
    parser.add_argument("run", metavar="RUN.h5", help="run file written by 'taichi-shrink run'")
    parser.add_argument("--at", type=float, required=True, metavar="STRAIN",
                        help="imposed strain of the picture")
    parser.add_argument("--mode", default="fragments", metavar="MODE",
                        help=f"one of {', '.join(MODES)} (default: fragments); 'strain' needs a "
                             f"snapshot stored at that strain (run --snapshot-at)")
    parser.add_argument("--out", required=True, metavar="F.png", help="PNG file to write")
    parser.add_argument("--width", type=int, default=None, metavar="W",
                        help="image width = height in pixels, even (default: ~10 px per lattice unit, "
                             "1024 for L = 80)")
    parser.add_argument("--colorbar", action="store_true",
                        help="append the colour bar of the strain palette (mode strain)")
    return parser


def lattice_from_run(run: RunData) -> Lattice:
    """The :class:`~taichi_shrink.lattice.Lattice` stored in a run file."""
    lat, beams = run.lattice, run.beams
    name = run.path or "run file"
    L = run.params.get("L")
    if L is None:
        L = int(round(float(np.max(lat["verts"]))))
    area = np.asarray(lat["area"], dtype=np.float64)
    rho = float(run.params.get("rho", 1.0) or 1.0)
    inertia = lat.get("inertia")
    inertia_area = np.zeros_like(area) if inertia is None else np.asarray(inertia) / rho
    if "edge" in beams:
        edge = np.asarray(beams["edge"], dtype=np.float64)
    else:   # older files: recompute the shared edges from the seeds
        again = voronoi_lattice(lat["seeds"], int(L), float(run.params.get("edge_tol", 1e-9)))
        if not (np.array_equal(again.beam_i, beams["i"]) and np.array_equal(again.beam_j, beams["j"])):
            raise InputFileError(f"run file {name!r} has no dataset beams/edge and its beams do not "
                                 f"match the lattice rebuilt from lattice/seeds")
        edge = again.beam_edge
    return Lattice(
        L=int(L), seeds=np.asarray(lat["seeds"]), polygon_vert_offset=np.asarray(lat["vert_offset"]),
        polygon_verts=np.asarray(lat["verts"], dtype=np.float64), polygon_area=area,
        polygon_centroid=np.asarray(lat["centroid"], dtype=np.float64),
        polygon_inertia_area=inertia_area,
        polygon_radius=np.asarray(lat["radius"]) if "radius" in lat else np.sqrt(area / math.pi),
        polygon_boundary=np.asarray(lat["boundary"], dtype=bool),
        beam_i=np.asarray(beams["i"], dtype=np.int32), beam_j=np.asarray(beams["j"], dtype=np.int32),
        beam_edge=edge)


def _snapshot_index(run: RunData, at: float) -> int:
    strains = np.asarray(run.snapshots.get("strain", np.zeros(0)), dtype=np.float64).reshape(-1)
    name = run.path or "run file"
    if strains.size == 0:
        raise ParameterError(f"parameter 'at' = {at:g}: mode 'strain' needs the state at that strain, "
                             f"and run file {name!r} stores no snapshots; rerun with --snapshot-at {at:g}")
    # a snapshot asked for at strain x is the run's first state at or after x, at most one
    # time step (or relax step) later: only such a snapshot is the state at `at`
    d = strains - at
    ok = (d >= -SNAPSHOT_TOLERANCE) & (d <= max(SNAPSHOT_TOLERANCE, 1.001 * _step_increment(run.params)))
    if not ok.any():
        listed = ", ".join(f"{s:.10g}" for s in strains)
        raise ParameterError(f"parameter 'at' = {at:g}: run file {name!r} stores the state that mode "
                             f"'strain' needs only at strains {listed}; choose one of them")
    k = int(np.flatnonzero(ok)[np.argmin(d[ok])])
    for key in ("displacement", "rotation", "beam_strain"):
        if key not in run.snapshots:
            raise InputFileError(f"run file {name!r} has no dataset snapshots/{key}")
    return k


def cmd_render(args: argparse.Namespace) -> int:
    """Run ``taichi-shrink render``; returns the exit status (0). Errors are raised as
    ParameterError / InputFileError / OutputPathError before anything is written."""
    from ..runfile import read_run
    from ..runtime import current, init
    from .frames import FrameRenderer, check_mode, check_width
    from .movie import write_png

    mode = check_mode(args.mode)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise ParameterError(f"parameter 'out' = {str(out)!r}: the name must end in .png")
    check_writable(out, "output image")
    at = float(args.at)
    if not math.isfinite(at) or at < 0:
        raise ParameterError(f"parameter 'at' = {args.at!r} is out of range; allowed: 0 <= at")
    run = read_run(args.run, snapshots=(mode == "strain"))
    lattice = lattice_from_run(run)
    check_width(args.width, lattice.L)
    final = run.final_strain if (run.history.get("strain") is not None or "final_strain" in run.attrs) else None
    if final is not None and at > final + SNAPSHOT_TOLERANCE:
        raise ParameterError(f"parameter 'at' = {at:g} is beyond the final strain {final:g} of run file "
                             f"{run.path!r}; allowed: 0 <= at <= {final:g}")
    broken_at = np.asarray(run.broken_at, dtype=np.float64)
    broken = np.nan_to_num(broken_at, nan=np.inf) <= at
    kw: dict = {}
    if mode == "strain":
        if "eps_th" not in run.beams:
            raise InputFileError(f"run file {run.path!r} has no dataset beams/eps_th (needed by mode 'strain')")
        k = _snapshot_index(run, at)
        snap = run.snapshots
        at = float(np.asarray(snap["strain"]).reshape(-1)[k])   # the stored state's own strain
        broken = np.nan_to_num(broken_at, nan=np.inf) <= at
        kw = dict(displacement=snap["displacement"][k], rotation=snap["rotation"][k],
                  beam_strain=snap["beam_strain"][k])
        broken = broken | np.isnan(kw["beam_strain"])
    eps_th = run.beams.get("eps_th", run.params.get("eps_th", 1.0))
    if current() is None:
        init(arch=getattr(args, "arch", None) or "cpu", threads=getattr(args, "threads", None) or 0)
    renderer = FrameRenderer(lattice, eps_th, args.width)
    try:
        frame = renderer.render(mode, broken=broken, strain=at, colorbar=bool(args.colorbar), **kw)
    finally:
        renderer.close()
    write_png(out, frame)
    log.info("wrote %s (%s, strain %g, %d x %d pixels)", out, mode, at, frame.shape[1], frame.shape[0])
    return 0
