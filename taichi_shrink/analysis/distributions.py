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

import os
from typing import Iterable

import numpy as np

from ..errors import ParameterError
from ..runfile import RunData
from .fragments import Fragments
from .network import BeamNetwork, NotComputedError, RunLike

__all__ = ["MassDistribution", "log_bins", "pooled_fragment_masses"]


def log_bins(lo: float, hi: float, per_decade: float = 5.0) -> np.ndarray:
    """Logarithmically spaced bin edges covering [lo, hi] with ``per_decade`` bins per
    factor of ten (at least one bin); ``lo`` and ``hi`` must be > 0."""
    if not (lo > 0 and hi > 0 and np.isfinite(lo) and np.isfinite(hi)):
        raise ParameterError(f"log bins need 0 < lo <= hi, got lo={lo!r}, hi={hi!r}")
    if per_decade <= 0:
        raise ParameterError(f"parameter 'per_decade' = {per_decade!r} is out of range; allowed: > 0")
    hi = max(hi, lo)
    n = max(1, int(np.ceil(np.log10(hi / lo) * per_decade - 1e-9)))
    # widen by a hair so that lo and hi fall inside
    return np.logspace(np.log10(lo) - 1e-9, np.log10(hi) + 1e-9, n + 1)


def pooled_fragment_masses(runs: Iterable[RunLike], strain: float, *, include_boundary: bool = False,
                           exclude_largest: bool = False) -> tuple[np.ndarray, int]:
    """Fragment masses [m0] of all ``runs`` at ``strain``, concatenated; and the number of runs."""
    parts, n = [], 0
    frag = Fragments(include_boundary)
    for r in runs:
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
        self.per_decade = float(per_decade)
        self.fixed_edges = None if edges is None else np.asarray(edges, dtype=float)
        self.include_boundary = bool(include_boundary)
        self.exclude_largest = bool(exclude_largest)
        self._r: dict | None = None

    def compute(self, runs: Iterable[RunLike], strain: float) -> "MassDistribution":
        """Pool the fragments of ``runs`` at ``strain`` and bin them; returns self."""
        if isinstance(runs, (str, os.PathLike, RunData, BeamNetwork)):
            runs = [runs]
        masses, n = pooled_fragment_masses(runs, strain, include_boundary=self.include_boundary,
                                           exclude_largest=self.exclude_largest)
        return self.compute_from_masses(masses, n_samples=n, strain=strain)

    def compute_from_masses(self, masses: np.ndarray, n_samples: int = 1,
                            strain: float = float("nan")) -> "MassDistribution":
        """Bin given masses [m0] (already pooled); returns self."""
        m = np.asarray(masses, dtype=float)
        m = m[m > 0]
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
