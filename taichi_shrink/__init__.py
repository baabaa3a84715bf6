"""taichi-shrink: shrinkage-induced cracking and fragmentation of a thin brittle layer.

A discrete element model (MODEL.md): Voronoi polygons joined by breakable Timoshenko
beams, tied to a substrate by springs, the beams' natural length shrinking in time.

Importing the package does not start Taichi; call :func:`init` first (the command line
does it for you)::

    import taichi_shrink as ts
    ts.init(arch="cpu", threads=2)
    result = ts.simulate(ts.Params(L=20, delta=0.3, seed=1), out="run.h5")
"""

from __future__ import annotations

__version__ = "0.1.0"

import os as _os  # noqa: E402

# Taichi prints a banner to stdout when imported; keep the command's output clean
# (set ENABLE_TAICHI_HEADER_PRINT=1 to see it).
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")

from .errors import (InputFileError, NumericalInstabilityError, OutputPathError,  # noqa: E402
                     ParameterError, TaichiShrinkError)
from .params import Params, load_params  # noqa: E402
from .runtime import init  # noqa: E402

__all__ = ["__version__", "Params", "load_params", "init", "build_lattice", "simulate",
           "Simulation", "read_run", "ParameterError", "InputFileError", "OutputPathError",
           "NumericalInstabilityError", "TaichiShrinkError"]


def __getattr__(name: str):
    # heavy pieces are imported on first use
    if name == "build_lattice":
        from .lattice import build_lattice
        return build_lattice
    if name in ("simulate", "Simulation"):
        from . import simulation
        return getattr(simulation, name)
    if name == "read_run":
        from .runfile import read_run
        return read_run
    raise AttributeError(f"module 'taichi_shrink' has no attribute {name!r}")
