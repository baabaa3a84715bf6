"""Sweeps: many runs over parameter points and samples, resumable, local or on Dask.

* :mod:`.spec` — the definition: :class:`SweepSpec` (base parameters, swept axes,
  samples, base seed), LIST parsing (:func:`parse_list`), run seeds and file names, the
  manifest ``sweep.json``.
* :mod:`.runner` — :func:`run_sweep`: local worker processes or a Dask cluster, batches
  of samples per worker, claims, skip-complete resume, progress and summary.
* :mod:`.report` — :func:`make_report`: the paper's figures and a table of a sweep folder,
  every number from :mod:`taichi_shrink.analysis`.
* :mod:`.cli` — ``taichi-shrink sweep`` and ``taichi-shrink report``.

Example
-------
>>> from taichi_shrink import Params
>>> from taichi_shrink.sweep import SweepSpec, run_sweep
>>> spec = SweepSpec.make(Params(L=20, until=0.05, threads=1), {"delta": [0.0, 0.5, 1.0]}, samples=4)
>>> summary = run_sweep(spec, "runs/", workers=2)          # doctest: +SKIP
"""

from __future__ import annotations

from .spec import (MANIFEST, RunSpec, SweepSpec, check_directory, format_value, load_sweep_config,
                   parse_list, read_manifest, run_name, run_seed, write_manifest)

__all__ = ["SweepSpec", "RunSpec", "parse_list", "run_name", "run_seed", "format_value",
           "load_sweep_config", "check_directory", "read_manifest", "write_manifest", "MANIFEST",
           "run_sweep", "SweepSummary", "run_is_complete", "make_report", "Report"]


def __getattr__(name: str):
    # the runner and the report import heavier modules: load them on first use
    if name in ("run_sweep", "SweepSummary", "run_is_complete"):
        from . import runner
        return getattr(runner, name)
    if name in ("make_report", "Report"):
        from . import report
        return getattr(report, name)
    raise AttributeError(f"module 'taichi_shrink.sweep' has no attribute {name!r}")
