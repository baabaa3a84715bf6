"""The part of a run file that fragment analysis needs, read once and checked.

A :class:`BeamNetwork` holds the polygons (masses, boundary flags) and the beams (their
two polygons and the strain at which each broke) of one run. Every analysis object
accepts a run file path, a :class:`~taichi_shrink.runfile.RunData` or a
:class:`BeamNetwork` (``RunLike``); a path is read with the snapshots left out, and
every defect of the file is reported as :class:`~taichi_shrink.errors.InputFileError`
naming the file.

Conventions (MODEL.md §7)
-------------------------
* A beam is **broken at strain ε** when ``broken_at <= ε``; ``NaN`` means it never broke.
* ``m0`` is the mean mass of *all* N polygons (boundary ones included), so on the
  standard lattice of N = L² unit-area cells m0 = ρ h · 1 cm² exactly.
* A strain is allowed in [0, final_strain] (a relative slack of 1e-9 at the top
  absorbs round-off in the recorded final strain).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import numpy as np

from ..errors import InputFileError, ParameterError, TaichiShrinkError
from ..runfile import RunData, read_run

__all__ = ["BeamNetwork", "RunLike", "NotComputedError", "strain_grid", "as_network",
           "STRAIN_SLACK", "MAX_GRID", "check_grid", "check_flag", "as_strain_array", "check_strain_list",
           "is_runlike", "run_list"]

#: relative slack allowed above the final strain of a run
STRAIN_SLACK = 1e-9

IN_MEMORY = "<in-memory run>"


class NotComputedError(TaichiShrinkError, RuntimeError):
    """A result of a compute object was read before its ``compute`` was called."""


def check_flag(name: str, value: Any) -> bool:
    """``value`` as a bool; raise :class:`ParameterError` unless it is True/False (or 0/1)."""
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, np.integer)) and value in (0, 1)):
        return bool(value)
    raise ParameterError(f"parameter {name!r} = {value!r} is not allowed; allowed: True or False")


def as_strain_array(strains: Any, name: str = "strain") -> np.ndarray:
    """``strains`` (a number or a 1-d list of numbers) as a 1-d float array; raise
    :class:`ParameterError` naming ``name`` if it is not numeric or not 1-d."""
    bad = strains is None or isinstance(strains, bytes) or np.iscomplexobj(strains)
    if not bad:
        try:
            s = np.atleast_1d(np.asarray(strains, dtype=float))
        except (TypeError, ValueError):
            bad = True
    if bad:
        raise ParameterError(f"parameter {name!r} = {strains!r} is not a number; allowed: a strain "
                             f"(a number >= 0) or a 1-d list of strains")
    if s.ndim != 1:
        raise ParameterError(f"parameter {name!r} must be a number or a 1-d list of numbers, got shape {s.shape}")
    return s


def check_strain_list(strains: Any, name: str = "strains") -> np.ndarray:
    """Explicit strains given to a compute object: a non-empty 1-d list of finite numbers
    >= 0 (the upper bound, each run's final strain, is checked when a run is read)."""
    s = as_strain_array(strains, name)
    if len(s) == 0:
        raise ParameterError(f"parameter {name!r} = {strains!r} is empty; allowed: one or more "
                             f"strains >= 0")
    bad = ~np.isfinite(s) | (s < 0.0)
    if bad.any():
        raise ParameterError(f"parameter {name!r} holds {s[np.argmax(bad)]:g}, which is out of range; "
                             f"allowed: finite strains >= 0")
    return s


def is_runlike(run: Any) -> bool:
    """Whether ``run`` is one run (a path, RunData or BeamNetwork), not a list of runs."""
    return isinstance(run, (str, os.PathLike, RunData, BeamNetwork))


def run_list(runs: Any, what: str) -> list:
    """``runs`` as a list: one run (path, RunData, BeamNetwork) becomes a list of one;
    anything not iterable raises :class:`ParameterError` naming ``what``."""
    if is_runlike(runs):
        return [runs]
    try:
        return list(runs)
    except TypeError:
        raise ParameterError(f"parameter 'runs' = {runs!r} is not allowed; {what} needs a run file "
                             f"path or a list of them (run files, RunData or BeamNetwork)") from None


@dataclass(frozen=True)
class BeamNetwork:
    """Polygons and beams of one run, as far as fragments are concerned.

    Attributes
    ----------
    path : str
        The run file (or ``"<in-memory run>"``), used in every error message.
    params : dict
        The run's parameters (``delta``, ``seed``, ``L`` …) as stored in the file.
    polygon_mass : (N,) float64
        m_i [g].
    polygon_boundary : (N,) bool
        Fixed boundary polygon (the wall).
    beam_i, beam_j : (B,) int64
        The two polygons of each beam.
    beam_broken_at : (B,) float64
        Imposed strain at which the beam broke; NaN where it never broke.
    final_strain : float
        Last imposed strain of the run.
    """

    path: str
    params: dict[str, Any]
    polygon_mass: np.ndarray
    polygon_boundary: np.ndarray
    beam_i: np.ndarray
    beam_j: np.ndarray
    beam_broken_at: np.ndarray
    final_strain: float
    attrs: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ sizes
    @property
    def n_polygons(self) -> int:
        """N, the number of polygons."""
        return len(self.polygon_mass)

    @property
    def n_beams(self) -> int:
        """B, the number of beams."""
        return len(self.beam_i)

    @property
    def m0(self) -> float:
        """Mean polygon mass over all N polygons [g]."""
        return float(self.polygon_mass.mean()) if self.n_polygons else float("nan")

    @property
    def delta(self) -> float:
        """Strength disorder δ of the run (NaN if the file does not say)."""
        return float(self.params.get("delta", float("nan")))

    @property
    def seed(self) -> int:
        """Random seed of the run (-1 if the file does not say)."""
        s = self.params.get("seed", -1)
        return int(s) if s is not None else -1

    @property
    def onset_strain(self) -> float:
        """ε_k: the strain of the first beam break; NaN if no beam broke."""
        b = self.beam_broken_at
        fin = b[np.isfinite(b)]
        return float(fin.min()) if len(fin) else float("nan")

    def node_mask(self, include_boundary: bool = False) -> np.ndarray:
        """(N,) bool: the polygons that can belong to a fragment."""
        if include_boundary:
            return np.ones(self.n_polygons, dtype=bool)
        return ~self.polygon_boundary

    # ---------------------------------------------------------------- strains
    @property
    def allowed_range(self) -> str:
        return f"0 <= strain <= {self.final_strain:.10g} (the run's final strain)"

    def check_strains(self, strains: Any) -> np.ndarray:
        """Return ``strains`` as a float array; raise :class:`ParameterError` naming the
        file and the allowed range if one lies outside [0, final_strain]."""
        s = as_strain_array(strains, "strain")
        top = self.final_strain * (1.0 + STRAIN_SLACK)
        bad = ~np.isfinite(s) | (s < 0.0) | (s > top)
        if bad.any():
            v = s[np.argmax(bad)]
            raise ParameterError(
                f"parameter 'strain' = {v:g} is outside the range of run file {self.path!r}; "
                f"allowed: {self.allowed_range}")
        return s

    # ------------------------------------------------------------- construct
    @classmethod
    def from_run(cls, run: "RunLike") -> "BeamNetwork":
        """Extract and check the network of ``run`` (a path, RunData or BeamNetwork)."""
        if isinstance(run, BeamNetwork):
            return run
        if isinstance(run, (str, os.PathLike)):
            run = read_run(Path(run), snapshots=False)
        if not isinstance(run, RunData):
            raise ParameterError(
                f"a run must be a run file path, a RunData or a BeamNetwork, not {type(run).__name__}")
        return _from_rundata(run)


RunLike = Union[str, os.PathLike, RunData, BeamNetwork]


def as_network(run: RunLike) -> BeamNetwork:
    """Shorthand for :meth:`BeamNetwork.from_run`."""
    return BeamNetwork.from_run(run)


def _from_rundata(run: RunData) -> BeamNetwork:
    name = run.path or IN_MEMORY

    def bad(msg: str) -> InputFileError:
        return InputFileError(f"run file {name!r} {msg}")

    lat, beams = run.lattice, run.beams
    if "broken_at" not in beams:
        raise bad("has no dataset beams/broken_at (the strain at which each beam broke)")
    for key in ("i", "j"):
        if key not in beams:
            raise bad(f"has no dataset beams/{key}")
    if "boundary" not in lat:
        raise bad("has no dataset lattice/boundary")
    if "mass" in lat:
        mass = np.asarray(lat["mass"], dtype=float)
    elif "area" in lat and "rho" in run.params:
        mass = np.asarray(lat["area"], dtype=float) * float(run.params["rho"])  # h = 1 cm
    else:
        raise bad("has neither lattice/mass nor lattice/area with params['rho']")
    boundary = np.asarray(lat["boundary"]).astype(bool)
    bi = np.asarray(beams["i"]).astype(np.int64)
    bj = np.asarray(beams["j"]).astype(np.int64)
    try:
        broken_at = np.asarray(beams["broken_at"], dtype=float)
    except (TypeError, ValueError):
        raise bad("has a non-numeric beams/broken_at") from None
    n = len(mass)
    if mass.ndim != 1 or boundary.shape != (n,):
        raise bad(f"has lattice/mass of shape {mass.shape} and lattice/boundary of shape "
                  f"{boundary.shape}; both must be (N,)")
    if not (bi.ndim == bj.ndim == broken_at.ndim == 1 and len(bi) == len(bj) == len(broken_at)):
        raise bad(f"has beams/i, beams/j, beams/broken_at of shapes {bi.shape}, {bj.shape}, "
                  f"{broken_at.shape}; all must be (B,)")
    if len(bi) and (min(bi.min(), bj.min()) < 0 or max(bi.max(), bj.max()) >= n):
        raise bad(f"has beams joining polygons outside 0..{n - 1}")
    if n and (not np.all(np.isfinite(mass)) or mass.min() <= 0):
        raise bad("has non-positive or non-finite polygon masses")
    try:
        final = float(run.final_strain)
    except (KeyError, IndexError, TypeError, ValueError):
        raise bad("records no final strain (attrs final_strain or history/strain)") from None
    if not np.isfinite(final) or final < 0:
        raise bad(f"has final strain {final!r}; expected a finite number >= 0")
    fin = broken_at[np.isfinite(broken_at)]
    if np.isinf(broken_at).any():
        raise bad("has infinite values in beams/broken_at (use NaN for intact beams)")
    if len(fin) and (fin.min() < 0 or fin.max() > final * (1 + STRAIN_SLACK)):
        raise bad(f"has beams/broken_at values in [{fin.min():g}, {fin.max():g}], outside "
                  f"[0, final strain {final:g}]")
    return BeamNetwork(path=name, params=dict(run.params), polygon_mass=mass,
                       polygon_boundary=boundary, beam_i=bi, beam_j=bj,
                       beam_broken_at=broken_at, final_strain=final, attrs=dict(run.attrs))


#: the most strains a grid may have (``analyze`` writes a row per strain and run, ``report``
#: holds its curves on it: far more than a run file resolves, and the bound keeps a typo from
#: asking for terabytes)
MAX_GRID = 100_000


def check_grid(n: Any, name: str = "parameter 'grid'") -> int:
    """``n`` as the number of strains of a grid: an integer, 2 <= n <= :data:`MAX_GRID`;
    else a :class:`ParameterError` naming it as ``name``."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 2 <= n <= MAX_GRID:
        raise ParameterError(f"{name} = {n!r} is out of range; allowed: an integer, 2 <= grid <= {MAX_GRID}")
    return int(n)


def strain_grid(final_strain: float, n: int) -> np.ndarray:
    """``n`` equally spaced strains from 0 to ``final_strain`` inclusive.

    Raises :class:`ParameterError` unless 2 <= n <= :data:`MAX_GRID` (:func:`check_grid`).
    """
    return np.linspace(0.0, float(final_strain), check_grid(n))
