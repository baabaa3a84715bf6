"""The observables of one run (MODEL.md §7) on a strain grid or at chosen strains.

Per strain: the broken fraction n_b, the number of fragments K, the largest fragment,
M1 and M2 with the largest left out, and M2/M1 (masses in units of m0). Per run: the
onset strain ε_k (first break) and the critical strain ε_c (the first breaking event
after which M2/M1 is largest — exact, found over every event, not only on the grid).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..errors import ParameterError
from .history import FragmentHistory, FragmentStats
from .network import BeamNetwork, NotComputedError, RunLike, check_flag, check_strain_list, strain_grid

__all__ = ["RunObservables", "DEFAULT_GRID"]

#: number of strains of the default grid, 0 … final strain
DEFAULT_GRID = 101


class RunObservables:
    """Observables of one run.

    Parameters
    ----------
    strains : sequence of float, optional
        The strains to evaluate at (each in [0, final strain]).
    grid : int, optional
        Evaluate on ``grid`` equally spaced strains from 0 to the run's final strain
        (default :data:`DEFAULT_GRID` when ``strains`` is not given either).
    include_boundary : bool
        Count boundary polygons as fragment polygons.

    Results after :meth:`compute`: ``stats`` (:class:`FragmentStats`) and its columns as
    properties (``strain``, ``broken_fraction``, ``fragments``, ``largest``, ``M1``,
    ``M2``, ``M2_over_M1``), ``onset_strain`` ε_k, ``critical_strain`` ε_c,
    ``max_M2_over_M1``, ``delta``, ``seed``, ``path``, ``history``.
    """

    def __init__(self, strains: Sequence[float] | None = None, grid: int | None = None,
                 include_boundary: bool = False) -> None:
        if strains is not None and grid is not None:
            raise ParameterError("give either 'strains' or 'grid', not both")
        if grid is not None:
            strain_grid(1.0, grid)   # validates grid
        self.strains = None if strains is None else check_strain_list(strains)
        self.grid = grid if (grid is not None or strains is not None) else DEFAULT_GRID
        self.include_boundary = check_flag("include_boundary", include_boundary)
        self._h: FragmentHistory | None = None

    def compute(self, run: RunLike) -> "RunObservables":
        """Evaluate the observables of ``run``; returns self."""
        h = FragmentHistory(self.include_boundary).compute(run)
        s = self.strains if self.strains is not None else strain_grid(h.final_strain, self.grid)
        self._stats = h.at(s)
        self._h = h
        return self

    def _need(self, name: str) -> FragmentHistory:
        if self._h is None:
            raise NotComputedError(f"RunObservables.{name} is not available before RunObservables.compute(run)")
        return self._h

    # ---------------------------------------------------------------- results
    @property
    def history(self) -> FragmentHistory:
        return self._need("history")

    @property
    def network(self) -> BeamNetwork:
        return self._need("network").network

    @property
    def stats(self) -> FragmentStats:
        self._need("stats")
        return self._stats

    @property
    def strain(self) -> np.ndarray:
        return self.stats.strain

    @property
    def broken_fraction(self) -> np.ndarray:
        """n_b(ε)."""
        return self.stats.broken_fraction

    @property
    def fragments(self) -> np.ndarray:
        """K(ε), every fragment counted."""
        return self.stats.fragments

    @property
    def largest(self) -> np.ndarray:
        """Largest fragment mass [m0]."""
        return self.stats.largest

    @property
    def M1(self) -> np.ndarray:
        return self.stats.M1

    @property
    def M2(self) -> np.ndarray:
        return self.stats.M2

    @property
    def M2_over_M1(self) -> np.ndarray:
        return self.stats.M2_over_M1

    @property
    def onset_strain(self) -> float:
        """ε_k."""
        return self._need("onset_strain").onset_strain

    @property
    def critical_strain(self) -> float:
        """ε_c."""
        return self._need("critical_strain").critical_strain

    @property
    def max_M2_over_M1(self) -> float:
        return self._need("max_M2_over_M1").max_M2_over_M1

    @property
    def delta(self) -> float:
        return self.network.delta

    @property
    def seed(self) -> int:
        return self.network.seed

    @property
    def path(self) -> str:
        return self.network.path

    def rows(self) -> list[dict[str, Any]]:
        """One dict per strain: the table columns plus delta, seed, eps_k, eps_c, file."""
        cols = self.stats.columns()
        extra = {"delta": self.delta, "seed": self.seed, "eps_k": self.onset_strain,
                 "eps_c": self.critical_strain, "file": self.path}
        out = []
        for r in range(len(self.stats)):
            row = {k: v[r].item() for k, v in cols.items()}
            row.update(extra)
            out.append(row)
        return out
