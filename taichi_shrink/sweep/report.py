"""``taichi-shrink report DIR --out FIGDIR``: the paper's figures and a table of a sweep.

Every number comes from :mod:`taichi_shrink.analysis`:

* the runs are grouped by δ (and any other swept parameter) by
  :class:`~taichi_shrink.analysis.Ensemble` on a grid of ``grid`` strains from 0 to the
  group's smallest final strain: n_b(ε), M_av(ε) with standard errors, ε_k and ε_c per
  run (mean, spread, standard error), max M_av;
* the fragment masses of a group at a strain are pooled by
  :class:`~taichi_shrink.analysis.MassDistribution` (all fragments, the largest too,
  log bins; masses in units of m₀, the mean polygon mass);
* the **table's fits** are made at the group's **final strain** ε_f (the last grid
  strain, deep in the fragmented phase): :func:`~taichi_shrink.analysis.fit_lognormal`
  on all pooled masses (μ, σ of log m, asymptotic errors) and
  :func:`~taichi_shrink.analysis.fit_cutoff_powerlaw` on all pooled masses
  (x_min = the smallest mass; τ, m_c with bootstrap errors, ``n_bootstrap`` resamples,
  seed 0);
* max M_av ∝ δ^−γ by :func:`~taichi_shrink.analysis.fit_gamma` over the groups with
  δ > 0 (weighted by the standard errors when all are finite).

Figures (each as PNG and PDF)::

    fig07_broken_fraction        n_b(ε) for every δ
    fig08_onset_strain           ε_k(δ) (and ε_c(δ)) with the line ε̄_th (1 − δ)
    fig09_average_mass           M_av(ε) for several δ; max M_av against δ, log–log, fitted γ
    fig10_mass_distribution_low  p(m) at several strains past ε_c, lowest δ
    fig11_collapse_low           their collapse Ψ(m/⟨m⟩) = ⟨m⟩ p(m) with a log-normal fit
    fig12_mass_distribution_high p(m) at ε_f, highest δ, with the cutoff power-law fit

and ``table.csv`` / ``table.json`` (one row per group; the JSON adds units, the γ fit,
the figure list, notes on any fit that could not be made, and the versions of the
software that made it). The data behind the
figures, to plot or fit anew (:data:`DATA_FILES`)::

    curves.csv           per group and grid strain: n_b, M_av, fragments, largest, with
                         their standard errors (Figs. 7, 9)
    distributions.csv    per pooled distribution and log bin: the mass range, count,
                         p(m), Ψ(m/⟨m⟩) with errors; ``set`` = ``final`` for every group at
                         its final strain (the table's fits, Fig. 12), ``past_eps_c`` for
                         the strains of Figs. 10–11
"""

from __future__ import annotations

import csv
import json
import logging
import math
import numbers
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..analysis.network import MAX_GRID, check_grid
from ..errors import InputFileError, ParameterError
from ..params import check_path
from ..runfile import check_writable, package_versions

__all__ = ["make_report", "Report", "sweep_files", "FIGURES", "TABLE_COLUMNS", "DATA_FILES", "CURVE_COLUMNS",
           "DISTRIBUTION_COLUMNS", "DEFAULT_GRID", "DEFAULT_PER_DECADE", "DEFAULT_BOOTSTRAP", "MAX_GRID",
           "MAX_PER_DECADE", "MAX_BOOTSTRAP", "low_delta_strains"]

log = logging.getLogger(__name__)

DEFAULT_GRID = 201
DEFAULT_PER_DECADE = 5.0
DEFAULT_BOOTSTRAP = 200
#: upper bounds of the options, checked before any work (grid: MAX_GRID, that of every strain
#: grid): p(m) has ``per_decade`` bins per decade of mass, and the cutoff fit of each group
#: one refit (a few milliseconds) per bootstrap resample; beyond these the report runs out
#: of memory (per_decade) or time (bootstrap: 1e5 resamples take minutes per group) without
#: being any better
MAX_PER_DECADE = 1000.0
MAX_BOOTSTRAP = 100_000

#: the data files written beside the figures and the table (module docstring)
DATA_FILES = ("curves.csv", "distributions.csv")
#: the columns of curves.csv after the grouping parameters
CURVE_COLUMNS = ("strain", "n_runs", "n_b", "n_b_sem", "M_av", "M_av_sem", "fragments", "fragments_sem",
                 "largest", "largest_sem")
#: the columns of distributions.csv after ``set`` and the grouping parameters
DISTRIBUTION_COLUMNS = ("strain", "n_runs", "n_fragments", "mean_mass", "bin", "m_lo", "m_hi", "m", "count",
                        "p", "p_err", "x", "psi", "psi_err")

#: figure names (each written as .png and .pdf)
FIGURES = ("fig07_broken_fraction", "fig08_onset_strain", "fig09_average_mass",
           "fig10_mass_distribution_low", "fig11_collapse_low", "fig12_mass_distribution_high")

#: the table's columns after the grouping parameters
TABLE_COLUMNS = ("n_runs", "eps_k_mean", "eps_k_std", "eps_k_sem", "eps_c_mean", "eps_c_std", "eps_c_sem",
                 "n_eps_c", "M_av_max", "M_av_max_sem", "M_av_max_strain", "fit_strain", "n_fragments",
                 "lognormal_mu", "lognormal_mu_err", "lognormal_sigma", "lognormal_sigma_err",
                 "tau", "tau_err", "m_c", "m_c_err", "cutoff_xmin")

UNITS = {"eps_k_mean": "strain", "eps_k_std": "strain", "eps_k_sem": "strain", "eps_c_mean": "strain",
         "eps_c_std": "strain", "eps_c_sem": "strain", "M_av_max": "m0", "M_av_max_sem": "m0",
         "M_av_max_strain": "strain", "fit_strain": "strain",
         "lognormal_mu": "log(m/m0)", "lognormal_mu_err": "log(m/m0)", "lognormal_sigma": "log(m/m0)",
         "lognormal_sigma_err": "log(m/m0)", "m_c": "m0", "m_c_err": "m0", "cutoff_xmin": "m0",
         "mass": "m0 = mean polygon mass"}


# -------------------------------------------------------------------- input
def sweep_files(directory: str | Path) -> list[Path]:
    """The complete run files of a sweep folder: those its manifest lists (in its order)
    that exist, or every ``*.h5`` in the folder without a manifest."""
    from .spec import read_manifest
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise InputFileError(f"sweep folder {str(d)!r} is a file, not a folder; give the folder of a sweep "
                             f"(the --out of taichi-shrink sweep)")
    if not d.is_dir():
        raise InputFileError(f"sweep folder {str(d)!r} does not exist")
    man = read_manifest(d)
    if man is not None:
        names = [r["file"] for r in man.get("runs", [])]
        _no_directories([d / n for n in names])
        files = [d / n for n in names if (d / n).is_file()]
        missing = len(names) - len(files)
        if missing:
            log.warning("%d of the %d runs of the sweep in %s have no file yet; the report uses the other %d",
                        missing, len(names), d, len(files))
    else:
        files = sorted(d.glob("*.h5"))
        _no_directories(files)
    if not files:
        raise InputFileError(f"sweep folder {str(d)!r} holds no run files")
    return files


def _no_directories(paths: Sequence[Path]) -> None:
    """Refuse a folder where a run file of the sweep should be (named like one)."""
    dirs = [p for p in paths if p.is_dir()]
    if dirs:
        raise InputFileError(f"run file {str(dirs[0])!r} is a directory, not a run file"
                             + (f" (and {len(dirs) - 1} more)" if len(dirs) > 1 else "")
                             + "; move it out of the sweep folder")


def low_delta_strains(eps_c: float, final: float, n: int = 4) -> np.ndarray:
    """``n`` strains past ε_c up to the final strain: ε_c + (ε_f − ε_c)·k/n, k = 1..n
    (just [ε_f] when ε_c is unknown or not below ε_f)."""
    if not (math.isfinite(eps_c) and eps_c < final):
        return np.array([final])
    return eps_c + (final - eps_c) * np.arange(1, n + 1) / n


def _check_out(out: Path) -> None:
    """Fail early if the figure folder cannot be made or written (creates nothing)."""
    if out.exists() and not out.is_dir():
        raise ParameterError(f"option '--out' = {str(out)!r} is a file; give a folder for the figures")
    anc = out
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK):
        raise ParameterError(f"option '--out' = {str(out)!r} cannot be written: no write permission in {str(anc)!r}")


def _label(params: dict[str, Any], keys: Sequence[str]) -> str:
    sym = {"delta": r"$\delta$", "a": "$a$", "L": "$L$"}
    parts = []
    for k in keys:
        v = params.get(k)
        parts.append(f"{sym.get(k, k)} = {v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool)
                     else f"{sym.get(k, k)} = {v}")
    return ", ".join(parts)


@dataclass
class _GroupResult:
    group: Any                               #: EnsembleGroup
    fit_strain: float
    n_fragments: int
    distribution: Any = None                 #: MassDistribution at fit_strain
    lognormal: Any = None
    cutoff: Any = None
    notes: list[str] = field(default_factory=list)


# ------------------------------------------------------------------- report
class Report:
    """The figures and table of a set of run files (compute object).

    Parameters
    ----------
    grid : strains of each group's n_b and M_av curves (2 .. :data:`MAX_GRID`).
    per_decade : logarithmic bins per decade of p(m) (> 0, at most :data:`MAX_PER_DECADE`).
    n_bootstrap : bootstrap resamples of the cutoff power-law fit (0 .. :data:`MAX_BOOTSTRAP`).
    include_boundary : count the boundary polygons as fragment polygons.

    After :meth:`compute`: ``ensemble``, ``results`` (per group: fits at the final strain),
    ``gamma`` (per series of the non-δ parameters), ``low`` and ``high`` (the
    distributions of Figs. 10–12), :meth:`rows` (the table) and :meth:`write`.
    """

    def __init__(self, grid: int = DEFAULT_GRID, per_decade: float = DEFAULT_PER_DECADE,
                 n_bootstrap: int = DEFAULT_BOOTSTRAP, include_boundary: bool = False) -> None:
        if isinstance(n_bootstrap, bool) or not isinstance(n_bootstrap, int) or not 0 <= n_bootstrap <= MAX_BOOTSTRAP:
            raise ParameterError(f"option '--bootstrap' = {n_bootstrap!r} is out of range; allowed: an integer, "
                                 f"0 <= bootstrap <= {MAX_BOOTSTRAP}")
        if isinstance(per_decade, bool) or not isinstance(per_decade, numbers.Real):
            raise ParameterError(f"option '--per-decade' = {per_decade!r} must be a number")
        if not (0 < per_decade <= MAX_PER_DECADE):
            raise ParameterError(f"option '--per-decade' = {per_decade!r} is out of range; allowed: "
                                 f"0 < per_decade <= {MAX_PER_DECADE:g}")
        check_grid(grid, "option '--grid'")
        self.grid, self.per_decade = grid, float(per_decade)
        self.n_bootstrap, self.include_boundary = n_bootstrap, bool(include_boundary)
        self.notes: list[str] = []
        self._done = False

    # ------------------------------------------------------------ compute
    def distribution(self, files: Sequence[str | Path], strain: float):
        """The pooled :class:`~taichi_shrink.analysis.MassDistribution` of ``files`` at ``strain``."""
        from ..analysis import MassDistribution
        return MassDistribution(per_decade=self.per_decade, include_boundary=self.include_boundary).compute(
            [str(f) for f in files], strain)

    def compute(self, files: Sequence[str | Path], progress: bool = False) -> "Report":
        """Analyse the run ``files`` (``progress``: a bar on stderr while they are read);
        returns self."""
        from ..analysis import Ensemble, fit_cutoff_powerlaw, fit_lognormal
        from ..analysis.network import BeamNetwork
        files = [str(f) for f in files]
        self.files = files
        self.ensemble = Ensemble(grid=self.grid, include_boundary=self.include_boundary).compute(
            files, progress=progress)
        self.keys = self.ensemble.group_keys
        self.other_keys = [k for k in self.keys if k != "delta"]
        self.eps_th = float(BeamNetwork.from_run(files[0]).params.get("eps_th", math.nan))
        self.results: list[_GroupResult] = []
        for g in self.ensemble.groups:
            eps_f = float(g.strains[-1])
            dist = self.distribution(g.files, eps_f)
            r = _GroupResult(group=g, fit_strain=eps_f, n_fragments=int(dist.n_fragments), distribution=dist)
            label = _label(g.params, self.keys).replace("$", "").replace("\\", "")
            try:
                r.lognormal = fit_lognormal(dist.masses)
            except ParameterError as exc:
                r.notes.append(f"{label}: no log-normal fit at strain {eps_f:g} ({exc})")
            try:
                r.cutoff = fit_cutoff_powerlaw(dist.masses, n_bootstrap=self.n_bootstrap, seed=0)
            except ParameterError as exc:
                r.notes.append(f"{label}: no cutoff power-law fit at strain {eps_f:g} ({exc})")
            self.notes += r.notes
            self.results.append(r)
        self.series = self._series()
        self.gamma = {s: self._gamma(s) for s in self.series}
        self.low = self._low()
        self.high = self._high()
        self._done = True
        return self

    def _series(self) -> dict[tuple, list[_GroupResult]]:
        out: dict[tuple, list[_GroupResult]] = {}
        for r in self.results:
            key = tuple(json.dumps(r.group.params.get(k)) for k in self.other_keys)
            out.setdefault(key, []).append(r)
        for v in out.values():
            v.sort(key=lambda r: r.group.delta)
        return out

    def _series_label(self, key: tuple) -> str:
        if not self.other_keys:
            return ""
        return _label({k: json.loads(v) for k, v in zip(self.other_keys, key)}, self.other_keys)

    def _gamma(self, key: tuple):
        from ..analysis import fit_gamma
        rs = [r for r in self.series[key] if r.group.delta > 0 and r.group.M_av_max > 0
              and math.isfinite(r.group.M_av_max)]
        if not rs:
            self.notes.append(f"{self._series_label(key) or 'all runs'}: no fit of gamma (no delta > 0 with "
                              f"max M_av > 0)")
            return None
        d = np.array([r.group.delta for r in rs])
        m = np.array([r.group.M_av_max for r in rs])
        e = np.array([r.group.M_av_max_sem for r in rs])
        try:
            if np.all(np.isfinite(e)) and np.all(e > 0):
                return fit_gamma(d, m, e)
            return fit_gamma(d, m)
        except ParameterError as exc:
            self.notes.append(f"{self._series_label(key) or 'all runs'}: no fit of gamma ({exc}; of the "
                              f"delta swept, those > 0 with max M_av > 0 enter: "
                              f"{', '.join(f'{x:g}' for x in d)})")
            return None

    def _low(self) -> dict[str, Any] | None:
        """Figs. 10-11: the lowest-δ group of the first series."""
        from ..analysis import fit_lognormal
        r = next(iter(self.series.values()))[0]
        g = r.group
        eps_c = g.eps_c_mean if math.isfinite(g.eps_c_mean) else g.M_av_max_strain
        strains = low_delta_strains(eps_c, r.fit_strain)
        dists = [self.distribution(g.files, float(s)) for s in strains]
        xs = [d.masses / d.mean_mass for d in dists if d.n_fragments]
        fit = None
        if xs:
            try:
                fit = fit_lognormal(np.concatenate(xs))
            except ParameterError as exc:
                self.notes.append(f"Fig. 11: no log-normal fit of the collapse ({exc})")
        return {"result": r, "eps_c": float(eps_c), "strains": [float(s) for s in strains], "dists": dists,
                "collapse_fit": fit}

    def _high(self) -> dict[str, Any]:
        """Fig. 12: the highest-δ group of the first series, at its final strain."""
        r = next(iter(self.series.values()))[-1]
        return {"result": r, "dist": self.distribution(r.group.files, r.fit_strain)}

    # -------------------------------------------------------------- table
    def rows(self) -> list[dict[str, Any]]:
        """The table: one dict per group (grouping parameters, then :data:`TABLE_COLUMNS`)."""
        self._need()
        out = []
        for r in self.results:
            s = r.group.summary()
            row = {k: s[k] for k in self.keys}
            for k in TABLE_COLUMNS[:11]:
                row[k] = s[k]
            ln, cp = r.lognormal, r.cutoff
            row.update(fit_strain=r.fit_strain, n_fragments=r.n_fragments,
                       lognormal_mu=ln.mu if ln else math.nan, lognormal_mu_err=ln.mu_err if ln else math.nan,
                       lognormal_sigma=ln.sigma if ln else math.nan,
                       lognormal_sigma_err=ln.sigma_err if ln else math.nan,
                       tau=cp.tau if cp else math.nan, tau_err=cp.tau_err if cp else math.nan,
                       m_c=cp.m_c if cp else math.nan, m_c_err=cp.m_c_err if cp else math.nan,
                       cutoff_xmin=cp.xmin if cp else math.nan)
            out.append({k: (v.item() if isinstance(v, np.generic) else v) for k, v in row.items()})
        return out

    def _need(self) -> None:
        if not self._done:
            from ..analysis import NotComputedError
            raise NotComputedError("Report results are not available before Report.compute(files)")

    # ------------------------------------------------------------ figures
    def figures(self) -> dict[str, Any]:
        """The figures as matplotlib :class:`~matplotlib.figure.Figure` objects, by name."""
        self._need()
        return {"fig07_broken_fraction": self._fig_nb(), "fig08_onset_strain": self._fig_onset(),
                "fig09_average_mass": self._fig_mav(), "fig10_mass_distribution_low": self._fig_low(),
                "fig11_collapse_low": self._fig_collapse(), "fig12_mass_distribution_high": self._fig_high()}

    def _colors(self, n: int):
        from matplotlib import colormaps
        cmap = colormaps["viridis"]
        return [cmap(0.9 * k / max(n - 1, 1)) for k in range(n)]

    @staticmethod
    def _figure(ncols: int = 1):
        from matplotlib.figure import Figure
        fig = Figure(figsize=(5.6 * ncols, 4.2), layout="constrained")
        axes = [fig.add_subplot(1, ncols, k + 1) for k in range(ncols)]
        return fig, axes

    def _title(self, key: tuple) -> str:
        lab = self._series_label(key)
        return f" ({lab})" if lab else ""

    def _fig_nb(self):
        fig, (ax,) = self._figure()
        for key, rs in self.series.items():
            for r, c in zip(rs, self._colors(len(rs))):
                g = r.group
                ax.plot(g.strains, g.n_b, color=c, label=_label(g.params, self.keys))
                if np.isfinite(g.n_b_sem).any():
                    ax.fill_between(g.strains, g.n_b - g.n_b_sem, g.n_b + g.n_b_sem, color=c, alpha=0.25, lw=0)
        ax.set_xlabel(r"imposed shrinkage strain $\varepsilon$ (dimensionless)")
        ax.set_ylabel(r"fraction of broken beams $n_b$ (dimensionless)")
        ax.set_title(r"Broken beams $n_b(\varepsilon)$ (band: standard error)")
        ax.legend(fontsize="small", ncols=2 if len(self.results) > 6 else 1)
        return fig

    def _fig_onset(self):
        fig, (ax,) = self._figure()
        markers = iter("osD^v<>")
        for key, rs in self.series.items():
            d = np.array([r.group.delta for r in rs])
            m = next(markers)
            ax.errorbar(d, [r.group.eps_k_mean for r in rs], yerr=[r.group.eps_k_std for r in rs], fmt=m,
                        ms=5, capsize=3, label=r"$\varepsilon_k$: first break, mean $\pm$ s.d." + self._title(key))
            ax.errorbar(d, [r.group.eps_c_mean for r in rs], yerr=[r.group.eps_c_std for r in rs], fmt=m,
                        mfc="none", ms=5, capsize=3,
                        label=r"$\varepsilon_c$: maximum of $M_2/M_1$, mean $\pm$ s.d." + self._title(key))
        dd = np.linspace(0.0, 1.0, 101)
        ax.plot(dd, self.eps_th * (1 - dd), "k--", lw=1,
                label=rf"$\bar\varepsilon_{{th}}(1-\delta)$, $\bar\varepsilon_{{th}}$ = {self.eps_th:g}")
        ax.set_xlabel(r"strength disorder $\delta$ (dimensionless)")
        ax.set_ylabel(r"strain (dimensionless)")
        ax.set_title(r"Onset strain $\varepsilon_k(\delta)$ and critical strain $\varepsilon_c(\delta)$")
        ax.set_xlim(-0.03, 1.03)
        ax.set_ylim(bottom=0)
        ax.legend(fontsize="small")
        return fig

    def _fig_mav(self):
        fig, (ax, bx) = self._figure(2)
        for key, rs in self.series.items():
            pick = sorted(set(np.linspace(0, len(rs) - 1, min(6, len(rs))).round().astype(int)))
            for k, c in zip(pick, self._colors(len(pick))):
                g = rs[k].group
                ax.plot(g.strains, g.M_av, color=c, label=_label(g.params, self.keys))
                if np.isfinite(g.M_av_sem).any():
                    ax.fill_between(g.strains, g.M_av - g.M_av_sem, g.M_av + g.M_av_sem, color=c, alpha=0.25, lw=0)
            pos = [r for r in rs if r.group.delta > 0 and r.group.M_av_max > 0]
            if pos:
                d = np.array([r.group.delta for r in pos])
                mm = np.array([r.group.M_av_max for r in pos])
                ee = np.array([r.group.M_av_max_sem for r in pos])
                bx.errorbar(d, mm, yerr=np.where(np.isfinite(ee), ee, 0), fmt="o", ms=5, capsize=3,
                            label="max $M_{av}$ (error: s.e.m.)" + self._title(key))
                gf = self.gamma.get(key)
                if gf is not None:
                    dd = np.geomspace(d.min(), d.max(), 50)
                    bx.plot(dd, gf(dd), "k--", lw=1,
                            label=rf"fit $A\,\delta^{{-\gamma}}$, $\gamma$ = {gf.gamma:.3g} $\pm$ {gf.gamma_err:.2g}")
        ax.set_xlabel(r"imposed shrinkage strain $\varepsilon$ (dimensionless)")
        ax.set_ylabel(r"$M_{av} = \langle M_2/M_1\rangle$  [$m_0$]")
        ax.set_title(r"Average fragment mass $M_{av}(\varepsilon)$")
        ax.legend(fontsize="small")
        _log_axes(bx)
        bx.set_xlabel(r"strength disorder $\delta$ (dimensionless)")
        bx.set_ylabel(r"max$_\varepsilon$ $M_{av}$  [$m_0$]")
        bx.set_title(r"Peak of $M_{av}$ against $\delta$ ($\delta > 0$)")
        if bx.get_legend_handles_labels()[0]:
            bx.legend(fontsize="small")
        fig.text(0.5, -0.02, r"$m_0$: mean polygon mass; $M_q$ sums over fragments without the largest",
                 ha="center", fontsize="small")
        return fig

    def _plot_dists(self, ax, dists, colors, collapse: bool) -> None:
        for d, c in zip(dists, colors):
            ok = d.counts > 0
            if not ok.any():
                continue
            x = d.x[ok] if collapse else d.centers[ok]
            y = d.psi[ok] if collapse else d.density[ok]
            e = d.psi_err[ok] if collapse else d.density_err[ok]
            e = np.vstack([np.minimum(e, 0.95 * y), e])      # keep the lower bar on a log axis
            ax.errorbar(x, y, yerr=e, fmt="o-", ms=4, lw=1, capsize=2, color=c,
                        label=rf"$\varepsilon$ = {d.strain:.4g} ({d.n_fragments} fragments)")
        _log_axes(ax)

    def _fig_low(self):
        fig, (ax,) = self._figure()
        low = self.low
        g = low["result"].group
        self._plot_dists(ax, low["dists"], self._colors(len(low["dists"])), collapse=False)
        ax.set_xlabel(r"fragment mass $m$  [$m_0$]")
        ax.set_ylabel(r"$p(m)$  [$1/m_0$]")
        ax.set_title(rf"Fragment masses past $\varepsilon_c$ = {low['eps_c']:.4g}, "
                     + _label(g.params, self.keys) + f" ({g.n_runs} runs)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
        return fig

    def _fig_collapse(self):
        fig, (ax,) = self._figure()
        low = self.low
        g = low["result"].group
        self._plot_dists(ax, low["dists"], self._colors(len(low["dists"])), collapse=True)
        fit = low["collapse_fit"]
        if fit is not None:
            xs = np.concatenate([d.x_edges for d in low["dists"] if d.n_fragments])
            xx = np.geomspace(xs.min(), xs.max(), 200)
            ax.plot(xx, fit.pdf(xx), "k--", lw=1.2,
                    label=rf"log-normal fit: $\mu$ = {fit.mu:.3g} $\pm$ {fit.mu_err:.2g}, "
                          rf"$\sigma$ = {fit.sigma:.3g} $\pm$ {fit.sigma_err:.2g}")
        ax.set_xlabel(r"$m/\langle m\rangle$ (dimensionless)")
        ax.set_ylabel(r"$\Psi = \langle m\rangle\, p(m)$ (dimensionless)")
        ax.set_title("Collapse of the mass distributions, " + _label(g.params, self.keys))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
        return fig

    def _fig_high(self):
        fig, (ax,) = self._figure()
        r, d = self.high["result"], self.high["dist"]
        self._plot_dists(ax, [d], ["C0"], collapse=False)
        cp = r.cutoff
        if cp is not None and d.n_fragments:
            mm = np.geomspace(cp.xmin, d.edges[-1], 200)
            ax.plot(mm, cp.pdf(mm) * cp.n_tail / d.n_fragments, "k--", lw=1.2,
                    label=rf"$p \propto m^{{-\tau}} e^{{-m/m_c}}$: $\tau$ = {cp.tau:.3g} $\pm$ {cp.tau_err:.2g}, "
                          rf"$m_c$ = {cp.m_c:.3g} $\pm$ {cp.m_c_err:.2g} $m_0$")
        ax.set_xlabel(r"fragment mass $m$  [$m_0$]")
        ax.set_ylabel(r"$p(m)$  [$1/m_0$]")
        ax.set_title("Fragment masses at high disorder, " + _label(r.group.params, self.keys)
                     + f" ({r.group.n_runs} runs)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
        return fig

    # ----------------------------------------------------------------- data
    def _group_values(self, g) -> list[Any]:
        return [g.params.get(k) for k in self.keys]

    def curves(self) -> tuple[list[str], list[list[Any]]]:
        """curves.csv: (columns, rows), a row per group and grid strain."""
        self._need()
        rows = []
        for r in self.results:
            g = r.group
            cols = [g.strains, np.full(len(g.strains), g.n_runs), g.n_b, g.n_b_sem, g.M_av, g.M_av_sem,
                    g.fragments_mean, g.fragments_sem, g.largest_mean, g.largest_sem]
            for values in zip(*cols):
                rows.append(self._group_values(g) + [v.item() if isinstance(v, np.generic) else v for v in values])
        return [*self.keys, *CURVE_COLUMNS], rows

    def distributions(self) -> tuple[list[str], list[list[Any]]]:
        """distributions.csv: (columns, rows), a row per pooled distribution and bin."""
        self._need()
        rows = []
        sets = [("final", r.group, r.distribution) for r in self.results]
        sets += [("past_eps_c", self.low["result"].group, d) for d in self.low["dists"]]
        for name, g, d in sets:
            if d is None or not d.n_fragments:
                continue
            for b in range(len(d.counts)):
                rows.append([name, *self._group_values(g), float(d.strain), int(d.n_samples), int(d.n_fragments),
                             float(d.mean_mass), b, float(d.edges[b]), float(d.edges[b + 1]), float(d.centers[b]),
                             int(d.counts[b]), float(d.density[b]), float(d.density_err[b]), float(d.x[b]),
                             float(d.psi[b]), float(d.psi_err[b])])
        return ["set", *self.keys, *DISTRIBUTION_COLUMNS], rows

    # -------------------------------------------------------------- write
    def table_json(self) -> dict[str, Any]:
        """The JSON table: columns, units, rows, the γ fits, notes."""
        rows = self.rows()
        gam = []
        for key, gf in self.gamma.items():
            entry = {k: json.loads(v) for k, v in zip(self.other_keys, key)}
            if gf is not None:
                entry.update(gamma=gf.gamma, gamma_err=gf.gamma_err, amplitude=gf.amplitude,
                             amplitude_err=gf.amplitude_err, n_points=gf.n_points, chi2=gf.chi2, dof=gf.dof,
                             weighted=gf.absolute_errors)
            gam.append(entry)
        return {"format": "taichi-shrink report", "format_version": 1,
                "columns": list(rows[0].keys()) if rows else [], "units": UNITS,
                "definitions": {
                    "eps_k": "strain of the first beam break of a run; mean, sample s.d. and s.e.m. over runs",
                    "eps_c": "strain of the first break after which M2/M1 is largest (a run's critical strain)",
                    "M_av_max": "maximum over the strain grid of M_av = <M2/M1> (largest fragment left out)",
                    "fit_strain": "strain of the fits: the group's final strain",
                    "lognormal": "maximum-likelihood log-normal of all pooled fragment masses at fit_strain",
                    "cutoff": "p(m) ~ m^-tau exp(-m/m_c), m >= cutoff_xmin (the smallest mass), maximum "
                              "likelihood, bootstrap errors",
                    "gamma": "max M_av = A delta^-gamma over delta > 0, least squares in log-log"},
                "settings": {"grid": self.grid, "per_decade": self.per_decade, "n_bootstrap": self.n_bootstrap,
                             "include_boundary": self.include_boundary},
                "versions": package_versions("numpy", "scipy", "matplotlib", "powerlaw"),
                "n_files": len(self.files), "rows": rows, "gamma": gam,
                "figures": [f"{n}.{ext}" for n in FIGURES for ext in ("png", "pdf")], "data": list(DATA_FILES),
                "notes": self.notes}

    def write(self, out: str | Path) -> list[Path]:
        """Write every figure (PNG, PDF) and the table (CSV, JSON) into folder ``out``."""
        out = Path(out)
        _check_out(out)
        figs = self.figures()
        check_writable(out / "table.csv", "report table")
        table = self.table_json()
        written = []
        for name, fig in figs.items():
            for ext in ("png", "pdf"):
                p = out / f"{name}.{ext}"
                _atomic(p, lambda tmp, fig=fig, ext=ext: fig.savefig(tmp, format=ext, dpi=150, bbox_inches="tight"))
                written.append(p)
        def write_json(tmp):
            with open(tmp, "w", encoding="utf-8") as fh:
                json.dump(_nan_to_none(table), fh, indent=1, allow_nan=False)
                fh.write("\n")
        csvs = {"table.csv": (table["columns"], [list(row.values()) for row in table["rows"]]),
                **dict(zip(DATA_FILES, (self.curves(), self.distributions())))}
        for name, (columns, data) in csvs.items():
            _atomic(out / name, lambda tmp, columns=columns, data=data: _write_csv(tmp, columns, data))
            written.append(out / name)
        _atomic(out / "table.json", write_json)
        written.append(out / "table.json")
        for n in self.notes:
            log.warning("%s", n)
        log.info("report: %d run file%s in %d group%s -> %s (%d figures, table.csv, table.json, %s)",
                 len(self.files), "" if len(self.files) == 1 else "s", len(self.results),
                 "" if len(self.results) == 1 else "s", out, len(figs), ", ".join(DATA_FILES))
        return written


def _write_csv(path, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """A CSV of ``columns`` and ``rows``, floats by repr (they read back to the same value)."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for row in rows:
            w.writerow([repr(v) if isinstance(v, float) else v for v in row])


def _log_axes(ax) -> None:
    """Log–log axes with labels on the decades only (minor labels overlap on short ranges)."""
    from matplotlib.ticker import NullFormatter
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    return obj


def _atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def make_report(directory: str | Path, out: str | Path, *, grid: int = DEFAULT_GRID,
                per_decade: float = DEFAULT_PER_DECADE, n_bootstrap: int = DEFAULT_BOOTSTRAP,
                include_boundary: bool = False, progress: bool = False) -> Report:
    """Analyse the sweep in ``directory`` and write its figures and table into ``out``
    (``progress``: a progress bar on stderr while the run files are read)."""
    check_path(directory, "directory", "a folder")
    check_path(out, "out", "a folder")
    rep = Report(grid=grid, per_decade=per_decade, n_bootstrap=n_bootstrap, include_boundary=include_boundary)
    out = Path(out)
    _check_out(out)
    rep.compute(sweep_files(directory), progress=progress)
    rep.write(out)
    return rep
