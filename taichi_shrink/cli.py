"""The ``taichi-shrink`` command line.

Every model parameter is an option of the same name as its key in a TOML config file
(``--strain-rate`` on the command line, ``strain_rate`` or ``strain-rate`` in the file), and
so are the other options of ``run`` and ``demo`` (:data:`OUTPUT_DEFAULTS`, :data:`RUN_OPTIONS`,
``out_dir``); options given on the command line override the file. Errors a user can fix print one
line naming the parameter or file and exit with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import logging
import math
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Iterator, Sequence

from . import __version__
from .errors import OutputPathError, ParameterError, TaichiShrinkError, Terminated
from .params import PARAM_DOCS, Params, build_params, config_sources, read_toml

log = logging.getLogger("taichi_shrink")

DEMO_DIR = Path("demo-output")


def _strain_list(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated strains, got {text!r}") from None


def add_param_arguments(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`Params` field (default None: "not given")."""
    parser.add_argument("--config", metavar="FILE.toml", help="TOML file of parameters (keys as the options below)")
    g = parser.add_argument_group("model parameters (defaults: MODEL.md Table I; see README)")
    for f in dataclasses.fields(Params):
        m = PARAM_DOCS[f.name]
        opt = "--" + f.name.replace("_", "-")
        unit = f" [{m['unit']}]" if m["unit"] else ""
        helptext = f"{m['doc']}{unit} (default {f.default!r})"
        typ = f.type if isinstance(f.type, str) else f.type.__name__
        if typ == "bool":
            g.add_argument(opt, dest=f.name, action=argparse.BooleanOptionalAction, default=None, help=helptext)
        else:
            conv = {"int": int, "float": float}.get(typ, str)
            g.add_argument(opt, dest=f.name, type=conv, default=None, help=helptext,
                           choices=m["choices"], metavar=f.name.upper() if not m["choices"] else None)


#: the options of ``run`` and ``demo`` besides the model parameters, with their defaults; a
#: config file may set them too, under the same names (``frame_every`` or ``frame-every``)
OUTPUT_DEFAULTS = {"movie": None, "fps": 30.0, "frame_every": None, "mode": "strain", "snapshot_at": [],
                   "snapshot_dir": None, "width": None}
#: the type each output option's value must have in a config file
_OUTPUT_TYPES = {"movie": str, "fps": float, "frame_every": float, "mode": str, "snapshot_at": list,
                 "snapshot_dir": str, "width": int, "out": str, "out_dir": str, "checkpoint_every": float}
#: the options of ``run`` alone besides the model parameters (also config-file keys)
RUN_OPTIONS = ("out", "checkpoint_every")


def _config_output(config: str, key: str, value):
    """An output option's value from a config file, checked against its type."""
    want = _OUTPUT_TYPES[key]
    where = f"config file {config!r}: key {key!r} = {value!r}"
    if want is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if want is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if want is str and isinstance(value, str):
        return value
    if want is list:
        if isinstance(value, str):
            try:
                return _strain_list(value)
            except argparse.ArgumentTypeError:
                pass
        elif isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                             for v in value):
            return [float(v) for v in value]
        raise ParameterError(f"{where} must be a list of strains, e.g. [0.02, 0.03]")
    kind = {float: "a number", int: "an integer", str: "a string"}[want]
    raise ParameterError(f"{where} must be {kind}")


def params_from_args(args: argparse.Namespace, outputs: Sequence[str] = ()) -> Params:
    """The model parameters: defaults, then the config file, then the command line. The
    config file may also set the command's ``outputs`` (option names), which are put on
    ``args`` where the command line left them unset; then the output options' defaults."""
    fields = [f.name for f in dataclasses.fields(Params)]
    values: dict = {}
    config = getattr(args, "config", None)
    if config is not None:
        values = read_toml(config, extra=outputs)
        for key in outputs:
            if key in values:
                value = _config_output(config, key, values.pop(key))
                if getattr(args, key, None) in (None, []):
                    setattr(args, key, value)
    from_file = set(values)
    given = {k: getattr(args, k) for k in fields if getattr(args, k, None) is not None}
    values.update(given)
    for key, default in OUTPUT_DEFAULTS.items():
        if hasattr(args, key) and getattr(args, key) is None:
            setattr(args, key, default)
    if values.get("seeds") is not None and "a" in values:
        log.warning("parameter 'a' = %s has no effect with a seeds file (%s): the lattice is the file's seeds "
                    "(the seed still draws the beams' thresholds)", values["a"], values["seeds"])
    # a refused value of the file is named with the file
    return build_params(values, config_sources(config, from_file - given.keys()) if config is not None else {})


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("pictures and movies")
    g.add_argument("--movie", metavar="OUT.mp4", help="stream a movie of the run into this MP4 file")
    g.add_argument("--fps", type=float, default=None, help="frames per second of the movie (default 30)")
    g.add_argument("--frame-every", type=float, default=None, metavar="STRAIN",
                   help="strain interval between movie frames (default until/200)")
    g.add_argument("--mode", default=None, help="picture mode: strain (default), cracks, fragments, lattice")
    g.add_argument("--snapshot-at", type=_strain_list, default=None, metavar="E1,E2,...",
                   help="store the state at these strains in the run file and write PNG stills")
    g.add_argument("--snapshot-dir", default=None, metavar="DIR", help="folder of the PNG stills")
    g.add_argument("--width", type=int, default=None, help="picture width in pixels (default ~10 px per l)")


def _live_output_class(args):
    """The rendering observer class when pictures are asked for, else None."""
    if not args.movie and not args.snapshot_at:
        return None
    try:
        from .viz.movie import LiveOutput
    except ImportError as exc:  # pragma: no cover - viz ships with the package
        log.warning("pictures are not available (%s); running without them", exc)
        return None
    return LiveOutput


#: the picture options, each with the options of which it needs one to change anything
_PICTURE_OPTIONS = (("fps", ("movie",)), ("frame_every", ("movie",)), ("mode", ("movie", "snapshot_at")),
                    ("snapshot_dir", ("snapshot_at",)), ("width", ("movie", "snapshot_at")))


def _check_picture_options(args, params: Params) -> None:
    """The picture options checked whether pictures are asked for or not, so that a bad
    value stops the command instead of going unused; one left without what it needs to
    change anything (``--fps`` without ``--movie``) is warned about."""
    from .viz.frames import check_mode, check_width
    from .viz.movie import MOVIE_SUFFIXES, check_fps, check_frame_every
    check_mode(args.mode)
    check_width(args.width, params.L)
    check_fps(args.fps)
    if args.frame_every is not None:
        check_frame_every(args.frame_every)
    if args.movie and Path(args.movie).suffix.lower() not in MOVIE_SUFFIXES:
        # as the movie writer says it, but before any folder is made
        raise ParameterError(f"movie file {str(args.movie)!r}: the name must end in {' or '.join(MOVIE_SUFFIXES)} "
                             f"(an H.264 MP4 is written)")

    def option(key: str) -> str:
        return "--" + key.replace("_", "-")

    for key, needs in _PICTURE_OPTIONS:
        if getattr(args, key) != OUTPUT_DEFAULTS[key] and not any(getattr(args, n) for n in needs):
            log.warning("option '%s' = %s changes nothing without %s", option(key), getattr(args, key),
                        " or ".join(option(n) for n in needs))


def checkpoint_path(out: Path) -> Path:
    """Where ``run --checkpoint-every`` keeps the state of the run that writes ``out``."""
    return out.with_name(out.name + ".checkpoint.npz")


#: a run that would write more checkpoints than this is warned about (each writes the whole
#: state: ~1 MB at L = 80), and told that FEW_CHECKPOINTS are plenty
MANY_CHECKPOINTS = 1000
FEW_CHECKPOINTS = 100


def _check_checkpoint(args, params: Params, out: Path) -> Path | None:
    """The checkpoint file of ``run``, checked: None without ``--checkpoint-every`` (a
    checkpoint left by an earlier run is warned about); the run resumes from it where it
    exists, which a movie cannot."""
    every = getattr(args, "checkpoint_every", None)
    path = checkpoint_path(out)
    if every is None:
        if path.exists():
            log.warning("a checkpoint of an earlier, interrupted run of %s is kept in %s; give "
                        "--checkpoint-every to resume from it (this run starts afresh and leaves it)", out, path)
        return None
    if not (math.isfinite(every) and 0 < every < params.until):
        raise ParameterError(f"option '--checkpoint-every' = {every!r} is out of range; allowed: a strain "
                             f"interval, 0 < checkpoint_every < until = {params.until:g}")
    if params.until / every > MANY_CHECKPOINTS:
        log.warning("option '--checkpoint-every' = %g writes about %d checkpoints to until = %g, the whole state "
                    "each time: the run slows down; %d is plenty (--checkpoint-every %g)", every,
                    round(params.until / every), params.until, FEW_CHECKPOINTS, params.until / FEW_CHECKPOINTS)
    if path.exists():                  # beside the run file, whose folder check_run_path tried
        from .simulation import Simulation
        strain = Simulation.checkpoint_strain(path)
        if args.movie:
            raise ParameterError(f"option '--movie': the run would resume from its checkpoint {str(path)!r} at "
                                 f"strain {strain:.6g}, and a movie cannot go on from there (its earlier frames "
                                 f"are not kept); resume without --movie, or remove the checkpoint to start afresh")
    return path


def _run_one(params: Params, out: Path, args, *, progress: bool = True):
    from .runfile import check_run_name, check_run_path
    from .runtime import init
    from .simulation import Simulation
    # the names and options first, then the paths (whose checks make the missing folders)
    check_run_name(out)
    _check_picture_options(args, params)
    snaps = sorted(args.snapshot_at)
    for x in snaps:
        if not (0 <= x <= params.until):
            raise ParameterError(f"option '--snapshot-at' = {x:g} is beyond the run; allowed: 0 <= strain <= until = {params.until:g}")
    check_run_path(out)
    checkpoint = _check_checkpoint(args, params, out)
    init(params.arch, params.threads, params.precision)
    sim = Simulation(params)
    observers = []
    live_cls = _live_output_class(args)
    if live_cls is not None:
        live = live_cls(sim.lattices[0], sim.specs[0].eps_th, movie=args.movie, fps=args.fps,
                        frame_every=args.frame_every, mode=args.mode, snapshot_at=snaps,
                        snapshot_dir=args.snapshot_dir or str(out.parent), width=args.width,
                        until=params.until)
        live.prepare()          # checks, and compiles the renderer outside the timed run
        observers.append(live)
    from .runfile import write_run
    if checkpoint is not None:
        def left_behind() -> str:
            if checkpoint.exists():
                return (f"no run file was written for the unfinished run; its state at the last checkpoint "
                        f"is kept in {checkpoint}: repeat the command to resume from it")
            return f"{_RUN_INTERRUPTED}; it had reached no checkpoint yet"
        args.interrupt_message = left_behind
    t0 = time.perf_counter()
    result = sim.run(observers=observers, snapshot_at=snaps, progress=progress, checkpoint=checkpoint,
                     checkpoint_every=getattr(args, "checkpoint_every", None), resume=checkpoint is not None)[0]
    wall = time.perf_counter() - t0
    result.path = write_run(out, result.data)
    return result, sim, wall


def _summary(result, sim, wall: float) -> str:
    beams = sim.model.n_beams
    onset = result.onset_strain
    steps = result.steps - result.first_step     # the steps of this command
    lines = [
        f"run file        {result.path}",
        f"layer           L = {sim.params[0].L}, {sim.model.n_polygons} polygons, {beams} beams, "
        f"a = {sim.params[0].a:g}, delta = {sim.params[0].delta:g}, seed = {sim.params[0].seed}",
        f"final strain    {result.data.final_strain:.5f}",
        f"onset strain    {onset:.5f}" if onset == onset else "onset strain    none (no beam broke)",
        f"broken fraction {result.broken_fraction:.4f}",
        f"speed           {steps / wall:.0f} steps/s, {steps * beams / wall:.3g} beam-steps/s "
        f"({steps} steps in {wall:.1f} s)",
    ]
    if result.first_step:
        lines.append(f"resumed         at step {result.first_step} (strain {result.data.attrs['resumed_at'][-1]:.5f}), "
                     f"from its checkpoint")
    return "\n".join(lines)


def cmd_run(args: argparse.Namespace) -> int:
    params = params_from_args(args, (*OUTPUT_DEFAULTS, *RUN_OPTIONS))
    if args.out is None:
        raise ParameterError("option '--out' is missing: give the run file to write, --out RUN.h5 "
                             "(or out = \"RUN.h5\" in the config file)")
    if not str(args.out):                  # Path("") is ".", a name the user never gave
        raise ParameterError("option '--out' = '' is empty: give the run file to write, --out RUN.h5 "
                             "(or out = \"RUN.h5\" in the config file)")
    result, sim, wall = _run_one(params, Path(args.out), args, progress=not args.quiet)
    print(_summary(result, sim, wall))
    return 0


def _check_out_dir(value: str | None) -> Path:
    """``demo``'s output folder: ``--out-dir`` (default ./demo-output), checked for a name
    that cannot be a folder (empty, or a file there or above it) before anything is made."""
    from .atomic import why_not_a_folder
    if value is None:
        return DEMO_DIR
    if not str(value):
        raise ParameterError("option '--out-dir' = '' is empty: give the folder to write into (made if "
                             f"missing), or leave it out for ./{DEMO_DIR}")
    out_dir = Path(value)
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputPathError(f"option '--out-dir' = {str(value)!r} is a file, not a folder; give a folder "
                              f"(made if missing), or leave it out for ./{DEMO_DIR}")
    blocked = why_not_a_folder(out_dir)
    if blocked is not None:
        raise OutputPathError(f"option '--out-dir' = {str(value)!r} cannot be made: {blocked}")
    return out_dir


def _made_folders(folder: Path) -> list[Path]:
    """The folders of ``folder`` (itself first, then its parents) that do not exist yet."""
    missing = []
    for p in (folder, *folder.parents):
        if p.exists() or p == p.parent:
            break
        missing.append(p)
    return missing


def cmd_demo(args: argparse.Namespace) -> int:
    params = params_from_args(args, (*OUTPUT_DEFAULTS, "out_dir"))
    out_dir = _check_out_dir(args.out_dir)
    if not args.movie:
        args.movie = str(out_dir / "demo.mp4")
    if not args.snapshot_at:
        u = params.until
        args.snapshot_at = [round(u * f, 6) for f in (0.5, 0.6, 0.7, 0.8, 1.0)]
    if not args.snapshot_dir:
        args.snapshot_dir = str(out_dir)
    new = _made_folders(out_dir)
    try:
        result, sim, wall = _run_one(params, out_dir / "demo.h5", args, progress=not args.quiet)
    except BaseException:
        for d in new:           # an error before anything was written leaves no empty folder
            try:
                d.rmdir()
            except FileNotFoundError:       # not made (the error came first)
                continue
            except OSError:                 # it holds what was written (a movie's frames)
                break
        raise
    print(_summary(result, sim, wall))
    print(f"movie           {args.movie}")
    print(f"stills          {args.snapshot_dir}/")
    return 0


#: subcommands that live with their subpackage: (module, name, add-arguments, command, help)
_SUBCOMMANDS = (
    (".analysis.cli", "analyze", "add_analyze_arguments", "cmd_analyze",
     "fragment statistics of run files at chosen strains"),
    (".viz.cli", "render", "add_render_arguments", "cmd_render",
     "draw a picture of a run file at a strain, or a movie of its crack evolution"),
    (".sweep.cli", "sweep", "add_sweep_arguments", "cmd_sweep",
     "run ensembles over parameter lists (resumable, local pool or Dask)"),
    (".sweep.cli", "report", "add_report_arguments", "cmd_report",
     "draw the paper's figures and the table from a sweep folder"),
    (".bench", "bench", "add_bench_arguments", "cmd_bench", "time the full time step"),
)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser that takes ``-1e-6``, ``-2E3`` and ``-inf`` as values (of options
    such as ``--dt``), as it takes ``-1`` and ``-0.5``, so that the parameter's range check
    names the value, instead of argparse calling the option's argument missing."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-inf$")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="taichi-shrink",
        description="Shrinkage-induced cracking and fragmentation of a thin brittle layer on a substrate "
                    "(discrete element model, MODEL.md). Options of 'run' are the model parameters; "
                    "a TOML config file takes the same names as keys.")
    parser.add_argument("--version", action="version", version=f"taichi-shrink {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="simulate one sample and write its run file")
    add_param_arguments(p)
    add_output_arguments(p)
    p.add_argument("--out", metavar="RUN.h5", help="run file to write (HDF5; required here or in the config file)")
    p.add_argument("--checkpoint-every", type=float, default=None, metavar="STRAIN",
                   help="save the run's state every STRAIN of strain in RUN.h5.checkpoint.npz; the same "
                        "command run again after an interruption resumes from it, with the same result "
                        "(default: no checkpoints)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="simulate a default layer; write a run file, a movie and stills into ./demo-output/")
    add_param_arguments(p)
    add_output_arguments(p)
    p.add_argument("--out-dir", default=None, help="output folder (default ./demo-output)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)

    for module, name, add, cmd, helptext in _SUBCOMMANDS:
        mod = importlib.import_module(module, __package__)
        p = sub.add_parser(name, help=helptext)
        getattr(mod, add)(p)
        p.set_defaults(func=getattr(mod, cmd))
    return parser


def configure_logging(verbose: int) -> None:
    """Log lines (INFO, DEBUG from ``-vv``) to stderr, so that stdout holds only what a
    command prints as its result (``run``'s summary, ``analyze``'s table line)."""
    level = logging.DEBUG if verbose > 1 else logging.INFO
    try:
        from rich.console import Console
        from rich.logging import RichHandler
        handler = RichHandler(console=Console(stderr=True), show_path=False)
        logging.basicConfig(level=level, format="%(message)s", handlers=[handler])
    except ImportError:  # pragma: no cover
        logging.basicConfig(level=level)


_RUN_INTERRUPTED = "no run file was written for the unfinished run (a movie keeps the frames drawn so far)"
#: what an interrupted command leaves behind (Ctrl-C: exit status 130; SIGTERM: 143)
_INTERRUPTED = {
    "run": _RUN_INTERRUPTED,
    "demo": _RUN_INTERRUPTED,
    "sweep": "the finished runs are kept; repeat the command to resume (runs in flight are lost)",
    "analyze": "no table was written",
    "render": "no picture or movie was written",
    "report": "the figures written so far are kept",
}


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`~taichi_shrink.errors.Terminated` (a
    KeyboardInterrupt) where the command is, so that it ends as after Ctrl-C; the handler
    before is put back afterwards. Outside the main thread, where Python cannot take
    signals, the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminated(signum, frame):
        raise Terminated()

    before = signal.signal(signal.SIGTERM, terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def stopped(exc: KeyboardInterrupt, what: str) -> int:
    """Say on stderr that the command was interrupted (Ctrl-C: exit status 130) or
    terminated (SIGTERM: 143), and ``what`` it leaves behind; returns the exit status."""
    how, status = ("terminated", 143) if isinstance(exc, Terminated) else ("interrupted", 130)
    print(f"taichi-shrink: {how}; {what}", file=sys.stderr)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    try:
        with sigterm_as_interrupt():
            return int(args.func(args) or 0)
    except TaichiShrinkError as exc:
        print(f"taichi-shrink: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        left = getattr(args, "interrupt_message", None)    # set by a command that knows better
        return stopped(exc, left() if left else _INTERRUPTED.get(args.command, "nothing was written"))


if __name__ == "__main__":
    sys.exit(main())
