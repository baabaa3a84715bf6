"""Ensemble statistics over many run files (MODEL.md §7), grouped by parameter set.

Runs are grouped by δ and by every other parameter whose value differs between the runs
(the random ``seed`` and the keys in :data:`DEFAULT_IGNORE`, which do not change the
physics, are not grouped by). Per group, on a common strain grid from 0 to the smallest
final strain of the group:

* n_b(ε) = ⟨N_broken / N_beams⟩ and M_av(ε) = ⟨M2/M1⟩ with standard errors
  (sample standard deviation with ddof = 1, divided by √n; NaN for a single run);
* ε_k and ε_c per run, their mean, standard deviation (the spread) and standard error;
* max M_av: the maximum of the mean curve M_av(ε) on the grid, with the standard error
  at that strain, and the strain where it is reached.

Example
-------
>>> ens = Ensemble(grid=200).compute(sorted(Path("runs").glob("*.h5")))   # doctest: +SKIP
>>> s = ens.summary(); s["delta"], s["M_av_max"], s["eps_c_mean"]          # doctest: +SKIP
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from ..errors import ParameterError
from .history import FragmentHistory
from .network import NotComputedError, RunLike, check_flag, check_strain_list, run_list, strain_grid

__all__ = ["Ensemble", "EnsembleGroup", "DEFAULT_IGNORE", "mean_sem"]

log = logging.getLogger(__name__)

#: parameters that are not grouped by: the sample's seed, run length and bookkeeping
DEFAULT_IGNORE = frozenset({
    "seed", "until", "record_every", "check_every", "max_displacement", "arch", "threads",
    "taichi_shrink_version", "taichi_version", "numpy_version"})

#: default number of grid strains of an ensemble
DEFAULT_ENSEMBLE_GRID = 201


def mean_sem(x: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard deviation (ddof = 1) and standard error of the mean along ``axis``,
    ignoring NaN; the deviation and error are NaN where fewer than two values are finite."""
    x = np.asarray(x, dtype=float)
    n = np.sum(np.isfinite(x), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.nansum(x, axis=axis)
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(x), x - np.expand_dims(mean, axis), 0.0)
        var = np.where(n > 1, np.sum(dev * dev, axis=axis) / np.maximum(n - 1, 1), np.nan)
        std = np.sqrt(var)
        sem = std / np.sqrt(np.maximum(n, 1))
    return mean, std, sem


@dataclass
class EnsembleGroup:
    """The runs of one parameter set and their statistics.

    Per-run arrays have a leading axis of length ``n_runs``; curves are on ``strains``.
    Masses are in units of m0.
    """

    params: dict[str, Any]          #: the grouping parameters' values (delta always)
    files: list[str]                #: the run files, in input order
    seeds: np.ndarray               #: (n,) int
    strains: np.ndarray             #: (S,) the common grid
    broken_fraction: np.ndarray     #: (n, S)
    fragments: np.ndarray           #: (n, S)
    largest: np.ndarray             #: (n, S) [m0]
    M2_over_M1: np.ndarray          #: (n, S) [m0]
    eps_k: np.ndarray               #: (n,) onset strain of each run
    eps_c: np.ndarray               #: (n,) critical strain of each run (NaN: none)
    max_M2_over_M1: np.ndarray      #: (n,) each run's exact maximum of M2/M1 [m0]
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def delta(self) -> float:
        return float(self.params.get("delta", float("nan")))

    @property
    def n_runs(self) -> int:
        return len(self.files)

    def _ms(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if name not in self._cache:
            self._cache[name] = mean_sem(getattr(self, name), axis=0)
        return self._cache[name]

    # curves -------------------------------------------------------------------
    @property
    def n_b(self) -> np.ndarray:
        """(S,) ⟨N_broken / N_beams⟩."""
        return self._ms("broken_fraction")[0]

    @property
    def n_b_sem(self) -> np.ndarray:
        return self._ms("broken_fraction")[2]

    @property
    def M_av(self) -> np.ndarray:
        """(S,) M_av(ε) = ⟨M2/M1⟩ [m0]."""
        return self._ms("M2_over_M1")[0]

    @property
    def M_av_sem(self) -> np.ndarray:
        return self._ms("M2_over_M1")[2]

    @property
    def fragments_mean(self) -> np.ndarray:
        return self._ms("fragments")[0]

    @property
    def fragments_sem(self) -> np.ndarray:
        return self._ms("fragments")[2]

    @property
    def largest_mean(self) -> np.ndarray:
        return self._ms("largest")[0]

    @property
    def largest_sem(self) -> np.ndarray:
        return self._ms("largest")[2]

    # scalars ------------------------------------------------------------------
    @property
    def eps_k_mean(self) -> float:
        return float(self._ms("eps_k")[0])

    @property
    def eps_k_std(self) -> float:
        return float(self._ms("eps_k")[1])

    @property
    def eps_k_sem(self) -> float:
        return float(self._ms("eps_k")[2])

    @property
    def eps_c_mean(self) -> float:
        return float(self._ms("eps_c")[0])

    @property
    def eps_c_std(self) -> float:
        return float(self._ms("eps_c")[1])

    @property
    def eps_c_sem(self) -> float:
        return float(self._ms("eps_c")[2])

    @property
    def _imax(self) -> int:
        return int(np.argmax(self.M_av))

    @property
    def M_av_max(self) -> float:
        """Maximum of the mean curve M_av(ε) on the grid [m0]."""
        return float(self.M_av[self._imax])

    @property
    def M_av_max_sem(self) -> float:
        """Standard error of M_av at the strain of its maximum [m0]."""
        return float(self.M_av_sem[self._imax])

    @property
    def M_av_max_strain(self) -> float:
        """The grid strain at which M_av(ε) is largest."""
        return float(self.strains[self._imax])

    def summary(self) -> dict[str, Any]:
        """The group's scalars as one flat dict."""
        out = dict(self.params)
        out.update(n_runs=self.n_runs, eps_k_mean=self.eps_k_mean, eps_k_std=self.eps_k_std,
                   eps_k_sem=self.eps_k_sem, eps_c_mean=self.eps_c_mean, eps_c_std=self.eps_c_std,
                   eps_c_sem=self.eps_c_sem, n_eps_c=int(np.isfinite(self.eps_c).sum()),
                   M_av_max=self.M_av_max, M_av_max_sem=self.M_av_max_sem,
                   M_av_max_strain=self.M_av_max_strain)
        return out


class Ensemble:
    """Statistics of many runs, grouped by parameter set.

    Parameters
    ----------
    grid : int
        Number of strains of each group's grid, 0 … the group's smallest final strain.
    strains : sequence of float, optional
        Explicit strains instead of the grid (each must lie in every run's range).
    include_boundary : bool
        Count boundary polygons as fragment polygons.
    ignore : iterable of str
        Parameters not to group by (default :data:`DEFAULT_IGNORE`).

    After :meth:`compute`: ``groups`` (list of :class:`EnsembleGroup`, sorted by δ then
    by the other grouping parameters), ``group_keys`` (the parameters grouped by, δ first),
    :meth:`summary` and :meth:`group`.
    """

    def __init__(self, grid: int = DEFAULT_ENSEMBLE_GRID, strains: Sequence[float] | None = None,
                 include_boundary: bool = False, ignore: Iterable[str] = DEFAULT_IGNORE) -> None:
        if strains is None:
            strain_grid(1.0, grid)
        self.grid = grid
        self.strains = None if strains is None else check_strain_list(strains)
        self.include_boundary = check_flag("include_boundary", include_boundary)
        self.ignore = _names("ignore", ignore)
        self._groups: list[EnsembleGroup] | None = None

    def compute(self, runs: Iterable[RunLike], progress: bool = False) -> "Ensemble":
        """Read every run, group, and evaluate; returns self. ``progress``: a progress bar
        on stderr while the runs are read (where there are several). ``runs``: a list
        of run files (or RunData, BeamNetwork); a single one is an ensemble of one."""
        from ..progress import counting
        runs = run_list(runs, "an ensemble")
        hist = []
        with counting("run files", len(runs), progress and len(runs) > 1) as done:
            for r in runs:
                hist.append(FragmentHistory(self.include_boundary).compute(r))
                done()
        if not hist:
            raise ParameterError("an ensemble needs at least one run file; got none")
        params = [h.network.params for h in hist]
        keys = sorted(set().union(*params) - self.ignore)
        enc = [{k: json.dumps(p.get(k), sort_keys=True) for k in keys} for p in params]
        differing = [k for k in keys if len({e[k] for e in enc}) > 1]
        group_keys = ["delta"] + [k for k in differing if k != "delta"]
        buckets: dict[tuple, list[int]] = {}
        for n, e in enumerate(enc):
            buckets.setdefault(tuple(e.get(k, "null") for k in group_keys), []).append(n)
        groups = []
        for members in buckets.values():
            groups.append(self._group(group_keys, [hist[m] for m in members]))
        groups.sort(key=lambda g: tuple(json.dumps(g.params[k], sort_keys=True) if k != "delta"
                                        else f"{float(g.params[k] or 0):020.12f}" for k in group_keys))
        self._groups, self._group_keys = groups, group_keys
        log.info("ensemble: %d run%s in %d group%s (grouped by %s)", len(hist), "" if len(hist) == 1 else "s",
                 len(groups), "" if len(groups) == 1 else "s", ", ".join(group_keys))
        return self

    def _group(self, group_keys: list[str], hs: list[FragmentHistory]) -> EnsembleGroup:
        p0 = hs[0].network.params
        gparams = {k: p0.get(k) for k in group_keys}
        if self.strains is not None:
            s = self.strains
        else:
            s = strain_grid(min(h.final_strain for h in hs), self.grid)
        tabs = [h.at(s) for h in hs]
        return EnsembleGroup(
            params=gparams, files=[h.network.path for h in hs],
            seeds=np.array([h.network.seed for h in hs], dtype=np.int64), strains=tabs[0].strain,
            broken_fraction=np.stack([t.broken_fraction for t in tabs]),
            fragments=np.stack([t.fragments for t in tabs]).astype(float),
            largest=np.stack([t.largest for t in tabs]),
            M2_over_M1=np.stack([t.M2_over_M1 for t in tabs]),
            eps_k=np.array([h.onset_strain for h in hs]),
            eps_c=np.array([h.critical_strain for h in hs]),
            max_M2_over_M1=np.array([h.max_M2_over_M1 for h in hs]))

    # ---------------------------------------------------------------- results
    @property
    def groups(self) -> list[EnsembleGroup]:
        if self._groups is None:
            raise NotComputedError("Ensemble.groups is not available before Ensemble.compute(runs)")
        return self._groups

    @property
    def group_keys(self) -> list[str]:
        self.groups
        return list(self._group_keys)

    def group(self, **params: Any) -> EnsembleGroup:
        """The one group whose grouping parameters match ``params`` (e.g. ``delta=0.3``)."""
        hits = [g for g in self.groups
                if all(k in g.params and _same(g.params[k], v) for k, v in params.items())]
        if len(hits) != 1:
            raise ParameterError(f"{len(hits)} ensemble groups match {params}; groups: "
                                 f"{[g.params for g in self.groups]}")
        return hits[0]

    def summary(self) -> dict[str, np.ndarray]:
        """Per group scalars as columns: the grouping parameters, n_runs, eps_k_* and
        eps_c_* (mean, std, sem), M_av_max, M_av_max_sem, M_av_max_strain."""
        rows = [g.summary() for g in self.groups]
        return {k: np.array([r[k] for r in rows]) for k in rows[0]}


    def gamma_fit(self):
        """γ of max M_av ∝ δ^−γ over the groups (δ > 0), weighted by the standard errors of
        max M_av (:func:`~taichi_shrink.analysis.fits.fit_gamma`). Needs one group per δ."""
        from .fits import fit_gamma
        s = self.summary()
        d = s["delta"].astype(float)
        if len(np.unique(d)) != len(d):
            raise ParameterError(f"gamma needs one group per delta, but the runs also differ in "
                                 f"{', '.join(self.group_keys[1:])}; select the runs of one parameter set")
        keep = d > 0
        err = s["M_av_max_sem"][keep]
        return fit_gamma(d[keep], s["M_av_max"][keep], err if np.all(np.isfinite(err) & (err > 0)) else None)


def _names(name: str, value: Any) -> frozenset[str]:
    """An iterable of parameter names as a frozenset; a lone string (whose letters would be
    taken as names) or anything else is refused with a :class:`ParameterError`."""
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError
        names = frozenset(value)
    except TypeError:
        raise ParameterError(f"parameter {name!r} = {value!r} is not allowed; allowed: a list or set of "
                             f"parameter names, e.g. {{'seed', 'until'}}") from None
    odd = [v for v in names if not isinstance(v, str)]
    if odd:
        raise ParameterError(f"parameter {name!r} holds {odd[0]!r}; allowed: parameter names (strings)")
    return names


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return bool(np.isclose(float(a), float(b), rtol=1e-12, atol=0.0))
    return a == b
