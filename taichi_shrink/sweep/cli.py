"""``taichi-shrink sweep`` and ``taichi-shrink report``.

::

    taichi-shrink sweep [--config F.toml] --L N --delta LIST --samples K [--until STRAIN]
                        [--workers W | --scheduler tcp://host:8786] [--batch B]
                        [--base-seed S] [--checkpoint-every STRAIN] --out DIR
    taichi-shrink report DIR --out FIGDIR

Every model parameter is an option that takes a LIST: ``0,0.3,0.65`` or
``start:stop:step`` (stop included). An option with several values is an axis of the
sweep; with one value it is shared by every run (``delta`` is always an axis). A config
file holds the same keys; arrays (``delta = [0.0, 0.5, 1.0]``) or range strings
(``delta = "0:1:0.1"``) are axes, and a ``[sweep]`` table may hold the sweep's own options
(``samples``, ``base_seed``, ``batch``, ``workers``, ``scheduler``, ``scheduler_timeout``,
``checkpoint_every``, ``out``). Options on the command line override the file.

Errors are raised as :class:`~taichi_shrink.errors.TaichiShrinkError`; ``taichi-shrink``
prints them on one line and exits with status 2. ``cmd_sweep`` returns 1 when some runs
failed or are held by another sweep process (the summary says which and why).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from typing import Any, Sequence

from ..errors import ParameterError, TaichiShrinkError
from ..params import PARAM_DOCS, Params, load_params
from .spec import NOT_SWEPT, RUNTIME, SweepSpec, load_sweep_config, option_name, parse_list

__all__ = ["add_sweep_arguments", "cmd_sweep", "add_report_arguments", "cmd_report",
           "spec_from_args", "build_parser", "main"]

log = logging.getLogger("taichi_shrink.sweep")


def add_sweep_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of ``taichi-shrink sweep`` to ``parser``; returns it."""
    from .runner import DEFAULT_BATCH
    parser.add_argument("--config", metavar="FILE.toml",
                        help="TOML file of parameters (arrays or 'start:stop:step' strings are swept) "
                             "and an optional [sweep] table of the options below (samples, base_seed, "
                             "batch, workers, scheduler, scheduler_timeout, checkpoint_every, out)")
    s = parser.add_argument_group("sweep")
    s.add_argument("--samples", type=int, default=None, metavar="K",
                   help="independent samples (runs) per parameter point, K >= 1")
    s.add_argument("--base-seed", type=int, default=None, metavar="S",
                   help="seed from which every run's seed is drawn (default 0)")
    s.add_argument("--out", default=None, metavar="DIR",
                   help="folder of the run files and the manifest sweep.json (made if missing; "
                        "required here or in the config's [sweep] table)")
    w = s.add_mutually_exclusive_group()
    w.add_argument("--workers", type=int, default=None, metavar="W",
                   help="local worker processes (default: the usable CPU cores)")
    w.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler, e.g. tcp://host:8786 "
                        "(needs pip install \"taichi-shrink[dask]\")")
    s.add_argument("--scheduler-timeout", type=float, default=None, metavar="SECONDS",
                   help="seconds to wait for the scheduler given by --scheduler (default 10)")
    s.add_argument("--batch", type=int, default=None, metavar="B",
                   help=f"runs simulated together as one system in a worker (default {DEFAULT_BATCH})")
    s.add_argument("--checkpoint-every", type=float, default=None, metavar="STRAIN",
                   help="save each batch's state every STRAIN of imposed strain, so that a killed sweep "
                        "continues its batches from there; 0 < STRAIN < until (default: no checkpoints)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    g = parser.add_argument_group(
        "model parameters: each takes a LIST, 'a,b,c' or 'start:stop:step' (stop included); "
        "several values make it an axis of the sweep")
    for f in dataclasses.fields(Params):
        if f.name in NOT_SWEPT:
            continue
        m = PARAM_DOCS[f.name]
        unit = f" [{m['unit']}]" if m["unit"] else ""
        extra = ""
        if f.name in RUNTIME:
            extra = "; one value (runtime option, not swept)"
            if f.name == "threads":
                extra += "; in a sweep: CPU threads per worker, default 1"
        choices = f"; one of {', '.join(m['choices'])}" if m["choices"] else ""
        g.add_argument(option_name(f.name), dest=f.name, default=None,
                       metavar="VALUE" if f.name in RUNTIME else "LIST",
                       help=f"{m['doc']}{unit} (default {f.default!r}{choices}{extra})")
    return parser


def spec_from_args(args: argparse.Namespace) -> tuple[SweepSpec, dict[str, Any]]:
    """The sweep definition and the run options (workers, batch, ...) from parsed options."""
    scalars: dict[str, Any] = {}
    axes: dict[str, list] = {}
    opts: dict[str, Any] = {}
    if getattr(args, "config", None):
        scalars, axes, opts = load_sweep_config(args.config)
    for f in dataclasses.fields(Params):
        if f.name in NOT_SWEPT:
            continue
        text = getattr(args, f.name, None)
        if text is None:
            continue
        vals = parse_list(f.name, text)
        scalars.pop(f.name, None)
        axes.pop(f.name, None)
        if len(vals) > 1 or f.name == "delta":
            axes[f.name] = vals
        else:
            scalars[f.name] = vals[0]
    for name in NOT_SWEPT:
        if name in scalars or name in axes:
            raise ParameterError(f"parameter {name!r} cannot be set in a sweep: each run's seed is drawn "
                                 f"from the base seed; use --base-seed")
    for name in RUNTIME:
        if name in axes:
            if len(axes[name]) > 1:
                raise ParameterError(f"option {option_name(name)!r} is a runtime option; give one value, not a list")
            scalars[name] = axes.pop(name)[0]
    scalars.setdefault("threads", 1)
    base = load_params(None, **scalars)
    samples = args.samples if args.samples is not None else opts.get("samples")
    if samples is None:
        raise ParameterError("option '--samples' is missing: give the number of runs per parameter point, "
                             "e.g. --samples 40 (or samples = 40 in the [sweep] table of --config)")
    base_seed = args.base_seed if args.base_seed is not None else opts.get("base_seed", 0)
    spec = SweepSpec.make(base, axes, samples, base_seed)
    from .runner import DEFAULT_BATCH

    def given(name: str, default: Any = None) -> Any:
        """The command line's value, else the [sweep] table's, else ``default``."""
        value = getattr(args, name)
        return value if value is not None else opts.get(name, default)
    # a local pool on the command line overrides a scheduler in the file, and the other way round
    scheduler = args.scheduler if args.scheduler is not None else \
        (opts.get("scheduler") if args.workers is None else None)
    workers = args.workers if args.workers is not None else \
        (opts.get("workers") if args.scheduler is None else None)
    out = given("out")
    if out is None:
        raise ParameterError("option '--out' is missing: give the sweep's folder, --out DIR "
                             "(or out = \"DIR\" in the [sweep] table of --config)")
    if not isinstance(out, str):
        raise ParameterError(f"option '--out' = {out!r} must be a folder name (a string)")
    if not out.strip():
        raise ParameterError(f"option '--out' = {out!r} is empty; give the sweep's folder, --out DIR "
                             f"(or out = \"DIR\" in the [sweep] table of --config)")
    if scheduler is not None and not isinstance(scheduler, str):
        raise ParameterError(f"option '--scheduler' = {scheduler!r} must be an address, e.g. tcp://host:8786")
    if scheduler is not None and not scheduler.strip():
        raise ParameterError(f"option '--scheduler' = {scheduler!r} is empty; give the address of a Dask "
                             f"scheduler, e.g. tcp://host:8786, or run with --workers N instead")
    for name in ("scheduler_timeout", "checkpoint_every"):
        v = given(name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ParameterError(f"option {option_name(name)!r} = {v!r} must be a number")
    # a timeout without a scheduler to wait for is a mistake (as --workers with --scheduler);
    # the file's timeout goes with the file's scheduler, which --workers may override
    timeout_alone = args.scheduler_timeout if args.scheduler_timeout is not None else \
        (opts.get("scheduler_timeout") if opts.get("scheduler") is None else None)
    if scheduler is None and timeout_alone is not None:
        raise ParameterError(f"option '--scheduler-timeout' = {timeout_alone!r} is given without '--scheduler': "
                             f"it is how long to wait for a Dask scheduler; give --scheduler ADDRESS too, or "
                             f"leave --scheduler-timeout out for local workers")
    run_opts = {"batch": given("batch", DEFAULT_BATCH), "workers": workers, "scheduler": scheduler,
                "scheduler_timeout": float(given("scheduler_timeout", 10.0)),
                "checkpoint_every": given("checkpoint_every"), "progress": not args.quiet, "out": out}
    return spec, run_opts


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run ``taichi-shrink sweep``; 0 when every run has its file, 1 when some failed or
    are held by another process."""
    from .runner import run_sweep
    spec, run_opts = spec_from_args(args)
    out = run_opts.pop("out")
    summary = run_sweep(spec, out, **run_opts)
    return 0 if summary.ok else 1


def add_report_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of ``taichi-shrink report`` to ``parser``; returns it."""
    from .report import DEFAULT_BOOTSTRAP, DEFAULT_GRID, DEFAULT_PER_DECADE, MAX_BOOTSTRAP, MAX_GRID, MAX_PER_DECADE
    parser.add_argument("dir", metavar="DIR", help="a sweep folder (its manifest sweep.json lists the runs; "
                                                   "without one every *.h5 in it is used)")
    parser.add_argument("--out", required=True, metavar="FIGDIR", help="folder for the figures (PNG and PDF) "
                                                                       "and the table (CSV and JSON)")
    parser.add_argument("--grid", type=int, default=DEFAULT_GRID, metavar="N",
                        help=f"strains of the n_b and M_av curves, 2 <= N <= {MAX_GRID} (default {DEFAULT_GRID})")
    parser.add_argument("--per-decade", type=float, default=DEFAULT_PER_DECADE, metavar="B",
                        help=f"logarithmic bins per decade of p(m), 0 < B <= {MAX_PER_DECADE:g} "
                             f"(default {DEFAULT_PER_DECADE:g})")
    parser.add_argument("--bootstrap", type=int, default=DEFAULT_BOOTSTRAP, metavar="N",
                        help=f"bootstrap resamples for the errors of tau and m_c, 0 <= N <= {MAX_BOOTSTRAP} "
                             f"(default {DEFAULT_BOOTSTRAP})")
    parser.add_argument("--include-boundary", action="store_true",
                        help="count the fixed boundary polygons as fragment polygons")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    return parser


def cmd_report(args: argparse.Namespace) -> int:
    """Run ``taichi-shrink report``; returns 0."""
    from .report import make_report
    make_report(args.dir, args.out, grid=args.grid, per_decade=args.per_decade,
                n_bootstrap=args.bootstrap, include_boundary=args.include_boundary,
                progress=not getattr(args, "quiet", False))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """A stand-alone parser with the two subcommands (``python -m taichi_shrink.sweep.cli``)."""
    parser = argparse.ArgumentParser(prog="taichi-shrink", description="Disorder sweeps and their report.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("sweep", help="run a sweep of parameter points x samples into a folder")
    add_sweep_arguments(p)
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("report", help="figures and a table of a sweep folder")
    add_report_arguments(p)
    p.set_defaults(func=cmd_report)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m taichi_shrink.sweep.cli``."""
    from ..cli import configure_logging, sigterm_as_interrupt, stopped
    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    try:
        with sigterm_as_interrupt():
            return int(args.func(args) or 0)
    except TaichiShrinkError as exc:
        print(f"taichi-shrink: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        return stopped(exc, "repeat the command to resume")


if __name__ == "__main__":
    sys.exit(main())
