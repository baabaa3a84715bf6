"""``taichi-shrink render``: a picture or a movie of a stored run, from the run file alone.

    taichi-shrink render RUN.h5 --at 0.02 --mode fragments --out F.png [--width W]
    taichi-shrink render RUN.h5 --at 0.02 --mode strain --out F.png [--width W] [--colorbar]
    taichi-shrink render RUN.h5 --mode cracks --out M.mp4 [--frame-every S] [--fps F] [--width W]

Modes ``fragments``, ``cracks`` and ``lattice`` need only the lattice and ``beams/broken_at``
(a beam is broken at strain ``at`` when ``broken_at <= at``), drawn on the layer at rest;
mode ``strain`` needs the state (displacements, rotations, beam strains) stored in the run
file's snapshots at that strain. A movie has a frame at every multiple of ``frame_every``
from 0 to the run's final strain, as ``run --movie`` has, and costs the run nothing: the
crack evolution of any stored run, of every run of a sweep; in mode ``strain`` it has a
frame at each stored state (``run --snapshot-at``). As ``run --movie`` has, the movie has
at most one frame per time step of the run (a smaller ``frame_every`` is raised to it, with
a warning), and one of more than ``MANY_FRAMES`` frames is warned about; one of more than
:data:`MAX_MOVIE_FRAMES` is refused.
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

import numpy as np

from ..errors import InputFileError, ParameterError
from ..lattice import Lattice, voronoi_lattice
from ..atomic import same_file
from ..runfile import RunData, check_writable

__all__ = ["add_render_arguments", "cmd_render", "lattice_from_run", "parse_strains",
           "SNAPSHOT_TOLERANCE", "MAX_MOVIE_FRAMES"]

log = logging.getLogger(__name__)

#: the most frames a movie of ``render`` may have (final strain / frame_every + 1): 9 hours
#: of movie at 30 fps, and about 6 hours to draw at L = 80 and 1024 x 1024 pixels; below it,
#: a movie of more than :data:`~taichi_shrink.viz.movie.MANY_FRAMES` is warned about, as
#: ``run --movie`` warns
MAX_MOVIE_FRAMES = 1_000_000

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


def _strain_per_step(params: dict) -> float:
    """The smallest strain increment of one time step (or one relax step) of a run [-]:
    strain_rate * dt (the elastic fast-forward's larger steps left out), or relax_step;
    0 where the run file's parameters do not tell."""
    try:
        if params.get("protocol") == "relax":
            inc = float(params.get("relax_step", 0.0))
        else:
            inc = float(params.get("strain_rate", 0.0)) * float(params.get("dt", 0.0))
    except (TypeError, ValueError):
        return 0.0
    return inc if math.isfinite(inc) and inc > 0 else 0.0


def _movie_strains(run: RunData, every: float, given: float | None) -> np.ndarray:
    """The strains of the frames of a movie of ``run`` drawn from ``broken_at``: k * every
    for k = 0, 1, ... up to the run's final strain, as ``run --movie`` has them, and as it
    does at most one per time step (finer frames would repeat the same picture): an
    ``every`` below the run's strain per step is raised to it, with a warning. A movie of
    more than :data:`MAX_MOVIE_FRAMES` frames is refused (``given``: the ``--frame-every``
    the user gave, None for the default), one of more than MANY_FRAMES warned about."""
    from .movie import MANY_FRAMES, warn_many_frames
    final = float(run.final_strain)
    step = _strain_per_step(run.params)
    if step > 0 and every < step * (1 - 1e-9):
        log.warning("parameter 'frame_every' = %g is less than the strain of one time step of run file %s "
                    "(%g): its pictures change at most once per step, so the movie has one frame per time "
                    "step, every %g of strain", every, run.path, step, step)
        every = step
    q = final / every
    n = math.floor(q * (1 + 1e-12)) + 1 if math.isfinite(q) else math.inf
    if n > MAX_MOVIE_FRAMES:
        count = f"{n:,}" if n < 1e15 else f"about {q:.3g}"
        shown = every if given is None else given
        raise ParameterError(f"option '--frame-every' = {shown!r} gives a movie of {count} frames to the final "
                             f"strain {final:g} of run file {run.path!r}; allowed: at most {MAX_MOVIE_FRAMES:,} "
                             f"frames (frame_every >= final strain / {MAX_MOVIE_FRAMES:,} = "
                             f"{final / MAX_MOVIE_FRAMES:.3g})")
    if n > MANY_FRAMES:
        warn_many_frames(every, n, final, default="the final strain / 200")
    return every * np.arange(n)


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
    parser.add_argument("--at", type=float, default=None, metavar="STRAIN",
                        help="imposed strain of the picture (a PNG)")
    parser.add_argument("--mode", default="fragments", metavar="MODE",
                        help=f"one of {', '.join(MODES)} (default: fragments); 'strain' needs a "
                             f"snapshot stored at that strain (run --snapshot-at); its movie has a frame "
                             f"at each stored one")
    parser.add_argument("--out", required=True, metavar="F.png|M.mp4",
                        help="PNG file to write (with --at), or MP4 movie of the crack evolution")
    parser.add_argument("--width", type=int, default=None, metavar="W",
                        help="image width = height in pixels, even (default: ~10 px per lattice unit, "
                             "1024 for L = 80)")
    parser.add_argument("--colorbar", action="store_true",
                        help="append the colour bar of the strain palette (mode strain)")
    parser.add_argument("--frame-every", type=float, default=None, metavar="STRAIN",
                        help="movie: strain interval between frames (default: the final strain / 200; at "
                             "most one frame per time step of the run, and at most 1,000,000 frames)")
    parser.add_argument("--fps", type=float, default=None, help="movie: frames per second (default 30)")
    parser.add_argument("-q", "--quiet", action="store_true", help="movie: no progress bar")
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


def _stored_strains(run: RunData) -> np.ndarray:
    """The strains of the states ``run`` stores for mode ``strain`` (none: empty);
    InputFileError where the file lacks a dataset that mode needs."""
    name = run.path or "run file"
    if "eps_th" not in run.beams:
        raise InputFileError(f"run file {name!r} has no dataset beams/eps_th (needed by mode 'strain')")
    strains = np.asarray(run.snapshots.get("strain", np.zeros(0)), dtype=np.float64).reshape(-1)
    if strains.size:
        for key in ("displacement", "rotation", "beam_strain"):
            if key not in run.snapshots:
                raise InputFileError(f"run file {name!r} has no dataset snapshots/{key}")
    return strains


def _stored_state(run: RunData, k: int, broken_at: np.ndarray) -> tuple[float, np.ndarray, dict[str, np.ndarray]]:
    """Stored state k of ``run``: its strain, the beams broken there (``broken_at`` <= it,
    NaN for intact beams taken as inf, or a NaN beam strain) and the arrays that
    :meth:`FrameRenderer.render` draws mode ``strain`` from."""
    snap = run.snapshots
    eps = float(np.asarray(snap["strain"]).reshape(-1)[k])
    state = dict(displacement=snap["displacement"][k], rotation=snap["rotation"][k],
                 beam_strain=snap["beam_strain"][k])
    return eps, (broken_at <= eps) | np.isnan(state["beam_strain"]), state


def _snapshot_index(run: RunData, at: float, strains: np.ndarray) -> int:
    """The stored state (of ``strains``, :func:`_stored_strains`) that is the state at ``at``."""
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
    return int(np.flatnonzero(ok)[np.argmin(d[ok])])


def _check_not_the_run(out: Path, run: str) -> None:
    """A ParameterError if the picture or movie ``out`` would replace the run file ``run``."""
    if str(run) and same_file(out, run):
        raise ParameterError(f"option '--out' = {str(out)!r} is the run file to draw; give another file name")


def cmd_render(args: argparse.Namespace) -> int:
    """Run ``taichi-shrink render``; returns the exit status (0). Errors are raised as
    ParameterError / InputFileError / OutputPathError before anything is written."""
    from ..runfile import read_run
    from ..runtime import current, init
    from .frames import FrameRenderer, check_mode, check_width
    from .movie import MOVIE_SUFFIXES, write_png

    mode = check_mode(args.mode)
    if not str(args.out):              # Path("") is ".", a name the user never gave
        raise ParameterError(f"parameter 'out' = '' is empty; give the picture to write, F.png (with --at), or "
                             f"a movie, {' or '.join('M' + x for x in MOVIE_SUFFIXES)}")
    out = Path(args.out)
    _check_not_the_run(out, args.run)
    if out.suffix.lower() in MOVIE_SUFFIXES:
        return _render_movie(args, mode, out)
    if out.suffix.lower() != ".png":
        raise ParameterError(f"parameter 'out' = {str(out)!r}: the name must end in .png (a picture, with "
                             f"--at) or {' or '.join(MOVIE_SUFFIXES)} (a movie)")
    for name in ("frame_every", "fps"):
        if getattr(args, name, None) is not None:
            raise ParameterError(f"option '--{name.replace('_', '-')}' is for a movie; give --out M.mp4, or "
                                 f"leave it out for a picture")
    if args.at is None:
        raise ParameterError("option '--at' is missing: give the strain of the picture, --at STRAIN (or "
                             "--out M.mp4 for a movie of the whole run)")
    if args.colorbar and mode != "strain":
        raise ParameterError(f"option '--colorbar' is for mode 'strain' (the colour bar of its strain palette); "
                             f"mode {mode!r} has no palette: leave it out, or give --mode strain")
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
    broken_at = np.nan_to_num(np.asarray(run.broken_at, dtype=np.float64), nan=np.inf)
    broken = broken_at <= at
    kw: dict = {}
    if mode == "strain":                 # drawn at the stored state's own strain
        at, broken, kw = _stored_state(run, _snapshot_index(run, at, _stored_strains(run)), broken_at)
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


def _render_movie(args: argparse.Namespace, mode: str, out: Path) -> int:
    """``render ... --out M.mp4``: frames at 0, frame_every, 2 frame_every, ... up to the
    run's final strain, each drawn from ``broken_at`` on the layer at rest; in mode
    ``strain``, a frame at each state the run file stores, in the order of their strains.
    Streamed into the movie; interrupted, it leaves no movie (nor a temporary file)."""
    from ..progress import counting
    from ..runfile import read_run
    from ..runtime import current, init
    from .frames import FrameRenderer, check_width
    from .movie import MovieWriter, check_fps, check_frame_every
    from .yuv import yuv420p_size

    if args.at is not None:
        raise ParameterError(f"option '--at' = {args.at:g} draws one picture: give --out F.png for it; a "
                             f"movie (--out {str(out)!r}) has its frames every --frame-every of strain")
    if args.colorbar:
        raise ParameterError("option '--colorbar' is for a still of mode 'strain'; a movie has no colour bar")
    if mode == "strain" and args.frame_every is not None:
        raise ParameterError("option '--frame-every': a movie of mode 'strain' has a frame at each state the "
                             "run file stores (run --snapshot-at), not at chosen strains; leave it out")
    fps = check_fps(30.0 if args.fps is None else args.fps)
    writer = MovieWriter(out, fps)                      # checks the path before anything is read
    run = read_run(args.run, snapshots=(mode == "strain"))
    lattice = lattice_from_run(run)
    check_width(args.width, lattice.L)
    broken_at = np.nan_to_num(np.asarray(run.broken_at, dtype=np.float64), nan=np.inf)
    if mode == "strain":
        strains = _stored_strains(run)
        if strains.size == 0:
            raise ParameterError(f"parameter 'mode' = 'strain': a strain frame needs the layer's state, and run "
                                 f"file {run.path!r} stores none; store states while the run goes (run "
                                 f"--snapshot-at E1,E2,...) or make the movie then (run --movie), or choose "
                                 f"cracks, fragments or lattice")
        order = np.argsort(strains, kind="stable")
    else:
        final = float(run.final_strain)
        if not (math.isfinite(final) and final >= 0):
            raise InputFileError(f"run file {run.path!r} has final strain {final!r}; expected a finite number >= 0")
        every = check_frame_every(final / 200.0 if args.frame_every is None else args.frame_every)
        # the frames of run --movie: k * every for k = 0, 1, ... up to the final strain
        strains = _movie_strains(run, every, args.frame_every)
        order = np.arange(len(strains))
    if current() is None:
        init(arch="cpu", threads=0)
    renderer = FrameRenderer(lattice, run.beams.get("eps_th", run.params.get("eps_th", 1.0)), args.width)
    planes = np.empty(yuv420p_size(renderer.height, renderer.width), dtype=np.uint8)
    try:
        with counting("frames", len(strains), not getattr(args, "quiet", False)) as done:
            for k in order:
                if mode == "strain":
                    eps, broken, state = _stored_state(run, k, broken_at)
                else:
                    eps, state = float(strains[k]), {}
                    broken = broken_at <= eps
                frame = renderer.render(mode, broken=broken, strain=eps, yuv=planes, **state)
                writer.append(frame, planes)
                planes = np.empty_like(planes)          # the writer keeps the planes it was given
                done()
        writer.close()
    except BaseException:
        writer.abort()
        raise
    finally:
        renderer.close()
    log.debug("movie %s: mode %s, %d frames at strains %g to %g", out, mode, len(strains), strains.min(),
              strains.max())
    return 0
