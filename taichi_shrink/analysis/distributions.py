"""Fragment mass distributions p(m, ε) on logarithmic bins, pooled over samples (MODEL §7).

The masses (units of m0) of the fragments of every run at one strain are pooled; the
density on logarithmic bins is p(m) = n_bin / (N_frag · Δm_bin), normalised so that
Σ p Δm = 1 over the pooled fragments, with Poisson errors √n_bin / (N_frag · Δm_bin).
For a data collapse, x = m / ⟨m⟩ and Ψ(x) = ⟨m⟩ p(m), with ⟨m⟩ the pooled mean mass, so
that p(m, ε) = ⟨m⟩⁻¹ Ψ(m / ⟨m⟩).

By default every fragment counts (the largest too); ``exclude_largest=True`` drops each
sample's largest fragment, as in the moments M_q.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Iterable

import numpy as np

from ..errors import ParameterError
from .fragments import Fragments
from .network import BeamNetwork, NotComputedError, RunLike, check_flag, run_list

log = logging.getLogger(__name__)

__all__ = ["MassDistribution", "log_bins", "pooled_fragment_masses"]


def log_bins(lo: float, hi: float, per_decade: float = 5.0) -> np.ndarray:
    """Logarithmically spaced bin edges covering [lo, hi] with ``per_decade`` bins per
    factor of ten (at least one bin); ``lo`` and ``hi`` must be > 0."""
    if not (_is_real(lo) and _is_real(hi) and lo > 0 and hi > 0 and np.isfinite(lo) and np.isfinite(hi)):
        raise ParameterError(f"log bins need 0 < lo <= hi, got lo={lo!r}, hi={hi!r}")
    per_decade = _check_per_decade(per_decade)
    hi = max(hi, lo)
    n = max(1, int(np.ceil(np.log10(hi / lo) * per_decade - 1e-9)))
    # widen by a hair so that lo and hi fall inside
    return np.logspace(np.log10(lo) - 1e-9, np.log10(hi) + 1e-9, n + 1)


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _check_per_decade(per_decade: Any) -> float:
    if not (_is_real(per_decade) and math.isfinite(per_decade) and per_decade > 0):
        raise ParameterError(f"parameter 'per_decade' = {per_decade!r} is out of range; allowed: > 0")
    return float(per_decade)


def _check_edges(edges: Any) -> np.ndarray:
    """Fixed bin edges [m0]: at least two, finite, > 0 and strictly increasing."""
    try:
        e = np.asarray(edges, dtype=float)
    except (TypeError, ValueError):
        e = None
    if e is None or e.ndim != 1 or len(e) < 2 or not np.all(np.isfinite(e)) or e.min() <= 0 \
            or np.any(np.diff(e) <= 0):
        raise ParameterError(f"parameter 'edges' = {edges!r} is not allowed; allowed: two or more "
                             f"finite bin edges > 0 [m0], strictly increasing")
    return e


def pooled_fragment_masses(runs: Iterable[RunLike], strain: float, *, include_boundary: bool = False,
                           exclude_largest: bool = False) -> tuple[np.ndarray, int]:
    """Fragment masses [m0] of all ``runs`` at ``strain``, concatenated; and the number of runs.

    ``runs``: run files (or RunData, BeamNetwork), or a single one."""
    parts, n = [], 0
    frag = Fragments(include_boundary)
    exclude_largest = check_flag("exclude_largest", exclude_largest)
    for r in run_list(runs, "a mass distribution"):
        f = frag.compute(BeamNetwork.from_run(r), strain)
        m = f.masses
        if exclude_largest and len(m):
            m = np.delete(m, f.largest_label)
        parts.append(m)
        n += 1
    return (np.concatenate(parts) if parts else np.zeros(0)), n


class MassDistribution:
    """Pooled fragment mass density at one strain.

    Parameters
    ----------
    per_decade : float
        Logarithmic bins per decade (default 5).
    edges : array, optional
        Fixed bin edges [m0] instead of bins spanning the data.
    include_boundary, exclude_largest : bool
        See the module docstring.

    Results after :meth:`compute`: ``masses`` (pooled, [m0]), ``n_samples``,
    ``n_fragments``, ``edges``, ``centers`` (geometric bin centres), ``counts``,
    ``density`` p(m), ``density_err``, ``mean_mass`` ⟨m⟩, and for the collapse ``x``
    (= centers / ⟨m⟩), ``x_edges``, ``psi`` Ψ(x) and ``psi_err``.
    """

    def __init__(self, per_decade: float = 5.0, edges: np.ndarray | None = None,
                 include_boundary: bool = False, exclude_largest: bool = False) -> None:
        self.per_decade = _check_per_decade(per_decade)
        self.fixed_edges = None if edges is None else _check_edges(edges)
        self.include_boundary = check_flag("include_boundary", include_boundary)
        self.exclude_largest = check_flag("exclude_largest", exclude_largest)
        self._r: dict | None = None

    def compute(self, runs: Iterable[RunLike], strain: float) -> "MassDistribution":
        """Pool the fragments of ``runs`` (run files, RunData or BeamNetwork, or a single
        one) at ``strain`` and bin them; returns self. Raises
        :class:`~taichi_shrink.errors.ParameterError` for an empty list of runs."""
        runs = run_list(runs, "a mass distribution")
        if not runs:
            raise ParameterError("a mass distribution needs at least one run file; got none")
        masses, n = pooled_fragment_masses(runs, strain, include_boundary=self.include_boundary,
                                           exclude_largest=self.exclude_largest)
        return self.compute_from_masses(masses, n_samples=n, strain=strain)

    def compute_from_masses(self, masses: np.ndarray, n_samples: int = 1,
                            strain: float = float("nan")) -> "MassDistribution":
        """Bin given masses [m0] (already pooled); returns self.

        Masses must be finite and >= 0 (zeros are left out); with none left the counts are
        0 and ``mean_mass``, ``x`` and ``psi`` are NaN (a warning is logged)."""
        try:
            m = np.asarray(masses, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ParameterError(f"parameter 'masses' = {masses!r} is not allowed; allowed: "
                                 f"fragment masses [m0], finite numbers >= 0") from None
        bad = ~np.isfinite(m) | (m < 0)
        if bad.any():
            raise ParameterError(f"parameter 'masses' holds {m[np.argmax(bad)]:g}; allowed: finite "
                                 f"fragment masses >= 0 [m0]")
        if isinstance(n_samples, (bool, np.bool_)) or not isinstance(n_samples, (int, np.integer)) \
                or n_samples < 0:
            raise ParameterError(f"parameter 'n_samples' = {n_samples!r} is out of range; allowed: an "
                                 f"integer >= 0")
        m = m[m > 0]
        if len(m) == 0:
            log.warning("mass distribution at strain %g: no fragments to bin; its mean mass, x and "
                        "psi are NaN", float(strain))
        if self.fixed_edges is not None:
            edges = self.fixed_edges
        elif len(m):
            edges = log_bins(m.min(), m.max(), self.per_decade)
        else:
            edges = np.array([1.0, 10.0])
        counts, _ = np.histogram(m, bins=edges)
        width = np.diff(edges)
        nf = len(m)
        norm = nf * width if nf else np.ones_like(width)
        mean = float(m.mean()) if nf else float("nan")
        self._r = dict(masses=m, n_samples=int(n_samples), n_fragments=nf, edges=edges,
                       centers=np.sqrt(edges[:-1] * edges[1:]), counts=counts,
                       density=counts / norm, density_err=np.sqrt(counts) / norm,
                       mean_mass=mean, strain=float(strain))
        return self

    def _get(self, key: str):
        if self._r is None:
            raise NotComputedError(f"MassDistribution.{key} is not available before MassDistribution.compute(runs, strain)")
        return self._r[key]

    @property
    def strain(self) -> float:
        return self._get("strain")

    @property
    def masses(self) -> np.ndarray:
        """Pooled fragment masses [m0]."""
        return self._get("masses")

    @property
    def n_samples(self) -> int:
        return self._get("n_samples")

    @property
    def n_fragments(self) -> int:
        return self._get("n_fragments")

    @property
    def edges(self) -> np.ndarray:
        """Bin edges [m0]."""
        return self._get("edges")

    @property
    def centers(self) -> np.ndarray:
        """Geometric bin centres [m0]."""
        return self._get("centers")

    @property
    def counts(self) -> np.ndarray:
        return self._get("counts")

    @property
    def density(self) -> np.ndarray:
        """p(m) [1/m0]."""
        return self._get("density")

    @property
    def density_err(self) -> np.ndarray:
        return self._get("density_err")

    @property
    def mean_mass(self) -> float:
        """⟨m⟩, the pooled mean fragment mass [m0]."""
        return self._get("mean_mass")

    @property
    def x(self) -> np.ndarray:
        """Rescaled bin centres m / ⟨m⟩."""
        return self.centers / self.mean_mass

    @property
    def x_edges(self) -> np.ndarray:
        return self.edges / self.mean_mass

    @property
    def psi(self) -> np.ndarray:
        """Ψ(x) = ⟨m⟩ p(m): the density of x = m/⟨m⟩."""
        return self.density * self.mean_mass

    @property
    def psi_err(self) -> np.ndarray:
        return self.density_err * self.mean_mass
