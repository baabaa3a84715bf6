"""``taichi-shrink analyze``: fragment statistics of run files as a CSV or HDF5 table.

::

    taichi-shrink analyze RUN.h5 [RUN.h5 ...] [--strains a,b,c | --grid N]
                          [--include-boundary] --out stats.csv|stats.h5 [-q]

One row per run and strain with the columns (masses in units of m0, the mean polygon
mass; ``fragments`` counts every fragment, M1 and M2 leave the largest out)::

    strain, broken_fraction, n_broken, fragments, largest, M1, M2, M2_over_M1,
    delta, seed, eps_k, eps_c, file

``eps_k`` (first break) and ``eps_c`` (first strain of the maximum of M2/M1) are per-run
values repeated on each of its rows. ``--grid N`` puts N equally spaced strains from 0
to each run's own final strain (default N = 101; 2 <= N <= :data:`MAX_GRID`). The table
may not be one of the run files read (it would replace the run). The HDF5 form holds the
same columns as datasets of the group ``stats`` (``file`` as UTF-8 strings) and one row per run in
the group ``runs`` (file, delta, seed, final_strain, eps_k, eps_c, max_M2_over_M1, m0 [g],
n_polygons, n_beams); it is readable with h5py alone, and its attributes record the
versions of the software that made it (``taichi_shrink_version``, ``numpy_version``,
``scipy_version``, ``h5py_version``).

``taichi_shrink/cli.py`` wires :func:`add_analyze_arguments` and :func:`cmd_analyze` into
the ``taichi-shrink`` command; errors are raised as
:class:`~taichi_shrink.errors.TaichiShrinkError` for it to report.
"""

from __future__ import annotations

import argparse
import csv
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..atomic import atomic_write, same_file
from ..errors import InputFileError, ParameterError
from ..runfile import check_writable
from .network import MAX_GRID, BeamNetwork
from .network import check_grid as network_check_grid
from .observables import DEFAULT_GRID, RunObservables

__all__ = ["add_analyze_arguments", "cmd_analyze", "analyze", "parse_strains", "COLUMNS",
           "write_table", "MAX_GRID"]

log = logging.getLogger(__name__)

#: the columns of the table, in order
COLUMNS = ("strain", "broken_fraction", "n_broken", "fragments", "largest", "M1", "M2",
           "M2_over_M1", "delta", "seed", "eps_k", "eps_c", "file")
_INT_COLUMNS = ("n_broken", "fragments", "seed")
_RUN_COLUMNS = ("file", "delta", "seed", "final_strain", "eps_k", "eps_c", "max_M2_over_M1",
                "m0", "n_polygons", "n_beams")
_SUFFIXES = {".csv": "csv", ".h5": "h5", ".hdf5": "h5"}


def add_analyze_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the options of ``taichi-shrink analyze`` to ``parser``; returns it."""
    parser.add_argument("runs", nargs="+", metavar="RUN.h5", help="run files to analyse")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--strains", metavar="a,b,c", default=None,
                       help="comma-separated imposed strains, each in [0, the run's final strain]")
    which.add_argument("--grid", metavar="N", type=int, default=None,
                       help=f"N equally spaced strains from 0 to each run's final strain "
                            f"(default {DEFAULT_GRID}; 2 <= N <= {MAX_GRID})")
    parser.add_argument("--include-boundary", action="store_true",
                        help="count the fixed boundary polygons as fragment polygons "
                             "(default: they are the wall, in no fragment)")
    parser.add_argument("--out", required=True, metavar="stats.csv|stats.h5",
                        help="output table: .csv, or .h5/.hdf5 for HDF5 (not one of the run files)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    return parser


def parse_strains(text: str) -> np.ndarray:
    """'0.01,0.02' -> array([0.01, 0.02]); a :class:`ParameterError` for anything else
    (an empty item, as in '0.01,,0.02' or '0.01,', is refused, as ``sweep`` refuses it)."""
    parts = [p.strip() for p in str(text).split(",")]
    if any(parts) and not all(parts):
        raise ParameterError(f"parameter 'strains' = {text!r} is malformed (an empty item); allowed: a "
                             f"comma-separated list of finite numbers, e.g. 0.01,0.02,0.03")
    parts = [p for p in parts if p]
    try:
        vals = np.array([float(p) for p in parts], dtype=float)
    except ValueError:
        raise ParameterError(f"parameter 'strains' = {text!r} must be a comma-separated list of "
                             f"numbers, e.g. 0.01,0.02,0.03") from None
    if len(vals) == 0 or not np.all(np.isfinite(vals)):
        raise ParameterError(f"parameter 'strains' = {text!r} must be a comma-separated list of "
                             f"finite numbers, e.g. 0.01,0.02,0.03")
    if len(np.unique(vals)) < len(vals):
        raise ParameterError(f"parameter 'strains' = {text!r} gives a strain twice; allowed: a "
                             f"comma-separated list of distinct finite numbers")
    return vals


def check_grid(grid: int | None) -> int | None:
    """``grid`` (the number of strains per run) if 2 <= grid <= :data:`MAX_GRID` or None,
    else a :class:`ParameterError` naming it."""
    return None if grid is None else network_check_grid(grid)


def check_not_an_input(out: str | os.PathLike, runs: Sequence[str | os.PathLike]) -> None:
    """A :class:`ParameterError` if the output table ``out`` is (the same file as) one of
    the run files ``runs``: writing it would replace the run."""
    for run in runs:
        if str(run) and same_file(out, run):
            raise ParameterError(f"option '--out' = {str(out)!r} is one of the run files to analyse "
                                 f"({str(run)!r}); give another file name")


def check_distinct(runs: Sequence[str | os.PathLike]) -> None:
    """A :class:`ParameterError` if one run file is given twice (under one name or two, as
    overlapping shell patterns give it): its rows would count twice in every average."""
    seen: list[str] = []
    for run in runs:
        for name in seen:
            if same_file(run, name):
                twice = f"as {name!r} and as {str(run)!r}" if name != str(run) else f"as {name!r} both times"
                raise ParameterError(f"run file {str(run)!r} is given twice ({twice}); its rows would count "
                                     f"twice: give each run file once")
        seen.append(str(run))


def _out_format(out: str | os.PathLike) -> str:
    suf = Path(out).suffix.lower()
    if suf not in _SUFFIXES:
        raise ParameterError(f"parameter 'out' = {str(out)!r} has an unknown suffix {suf!r}; "
                             f"allowed: .csv, .h5, .hdf5")
    return _SUFFIXES[suf]


def analyze(runs: Sequence[str | os.PathLike], *, strains: Sequence[float] | None = None,
            grid: int | None = None, include_boundary: bool = False, progress: bool = False
            ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The table of ``taichi-shrink analyze`` as columns: (rows, per-run summary);
    ``progress``: a progress bar on stderr over the run files (where there are several)."""
    from ..progress import counting
    if strains is None and grid is None:
        grid = DEFAULT_GRID
    rows: dict[str, list] = {c: [] for c in COLUMNS}
    per_run: dict[str, list] = {c: [] for c in _RUN_COLUMNS}
    with counting("run files", len(runs), progress and len(runs) > 1) as done:
        for path in runs:
            _analyze_one(path, strains, grid, include_boundary, rows, per_run)
            done()
    table = {c: np.concatenate(v) for c, v in rows.items()}
    for c in _INT_COLUMNS:
        table[c] = table[c].astype(np.int64)
    table["file"] = table["file"].astype(str)
    runs_t = {c: np.asarray(v) for c, v in per_run.items()}
    runs_t["file"] = runs_t["file"].astype(str)
    return table, runs_t


def _analyze_one(path, strains, grid, include_boundary, rows: dict[str, list], per_run: dict[str, list]) -> None:
    """Append one run file's rows and summary to the columns of :func:`analyze`."""
    net = BeamNetwork.from_run(path)
    if strains is not None:
        net.check_strains(strains)
    obs = RunObservables(strains=strains, grid=grid, include_boundary=include_boundary).compute(net)
    cols = obs.stats.columns()
    k = len(obs.stats)
    for c, v in cols.items():
        rows[c].append(np.asarray(v))
    for c, v in (("delta", obs.delta), ("seed", obs.seed), ("eps_k", obs.onset_strain),
                 ("eps_c", obs.critical_strain), ("file", str(path))):
        rows[c].append(np.full(k, v, dtype=object if c == "file" else None))
    for c, v in (("file", str(path)), ("delta", obs.delta), ("seed", obs.seed),
                 ("final_strain", net.final_strain), ("eps_k", obs.onset_strain),
                 ("eps_c", obs.critical_strain), ("max_M2_over_M1", obs.max_M2_over_M1),
                 ("m0", net.m0), ("n_polygons", net.n_polygons), ("n_beams", net.n_beams)):
        per_run[c].append(v)
    log.debug("%s: delta=%g seed=%d eps_k=%.6g eps_c=%.6g max M2/M1=%.6g", path, obs.delta,
              obs.seed, obs.onset_strain, obs.critical_strain, obs.max_M2_over_M1)


def write_table(out: str | os.PathLike, table: dict[str, np.ndarray],
                runs: dict[str, np.ndarray] | None = None, attrs: dict[str, Any] | None = None) -> Path:
    """Write the columns to ``out`` (.csv or .h5/.hdf5), atomically (temporary file + rename)."""
    fmt = _out_format(out)
    p = check_writable(out, "output table")
    with atomic_write(p) as tmp:
        if fmt == "csv":
            n = len(table["strain"])
            with open(tmp, "w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh)
                w.writerow(COLUMNS)
                cols = [table[c].tolist() for c in COLUMNS]
                for r in range(n):
                    w.writerow([col[r] for col in cols])
        else:
            import h5py
            with h5py.File(tmp, "w") as f:
                f.attrs["format"] = "taichi-shrink analysis"
                f.attrs["format_version"] = 1
                f.attrs["mass_unit"] = "m0 (mean polygon mass)"
                for k, v in (attrs or {}).items():
                    f.attrs[k] = v
                for gname, cols in (("stats", table), ("runs", runs or {})):
                    g = f.create_group(gname)
                    for c, v in cols.items():
                        if v.dtype.kind in "US":
                            g.create_dataset(c, data=np.asarray(v, dtype=object),
                                             dtype=h5py.string_dtype("utf-8"))
                        else:
                            g.create_dataset(c, data=v)
    return p


def cmd_analyze(args: argparse.Namespace) -> int:
    """Run ``taichi-shrink analyze`` with parsed ``args``; returns the exit status (0).

    Raises :class:`~taichi_shrink.errors.ParameterError` (bad option, an ``--out`` that is
    one of the run files, strain outside a run's range — naming the file and the range) or
    :class:`~taichi_shrink.errors.InputFileError` (missing, truncated or incomplete run
    file, no ``beams/broken_at``) for the caller to report.
    """
    grid = check_grid(getattr(args, "grid", None))       # first: nothing is read or written before
    strains = parse_strains(args.strains) if getattr(args, "strains", None) is not None else None
    if not str(args.out):
        raise ParameterError("option '--out' = '' is empty; give the table to write: stats.csv, or "
                             "stats.h5 / stats.hdf5 for HDF5")
    if any(not str(r) for r in args.runs):       # Path("") is ".", a name the user never gave
        raise InputFileError("run file name '' is empty; give the run files to analyse, RUN.h5 ...")
    check_not_an_input(args.out, args.runs)
    check_distinct(args.runs)
    _out_format(args.out)
    check_writable(args.out, "output table")
    include_boundary = bool(getattr(args, "include_boundary", False))
    t0 = time.perf_counter()
    table, runs = analyze(args.runs, strains=strains, grid=grid, include_boundary=include_boundary,
                          progress=not getattr(args, "quiet", False))
    from ..runfile import package_versions
    p = write_table(args.out, table, runs, attrs={"include_boundary": include_boundary,
                                                  **package_versions("numpy", "scipy", "h5py")})
    dt = time.perf_counter() - t0
    log.debug("analysed %d runs in %.3f s", len(args.runs), dt)
    print(f"wrote {p}: {len(table['strain'])} rows, {len(args.runs)} run{'s' if len(args.runs) != 1 else ''}"
          f" ({dt:.2f} s)")
    return 0


def _main(argv: Sequence[str] | None = None) -> int:  # pragma: no cover - convenience entry
    """Stand-alone entry point, ``python -m taichi_shrink.analysis.cli``."""
    from ..errors import TaichiShrinkError
    parser = add_analyze_arguments(argparse.ArgumentParser(prog="taichi-shrink analyze"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return cmd_analyze(args)
    except TaichiShrinkError as exc:
        print(f"taichi-shrink analyze: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
