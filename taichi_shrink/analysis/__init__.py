"""Fragments and the paper's observables from run files (MODEL.md §7).

Everything here reads run files only (no Taichi). Masses are in units of m0, the mean
polygon mass, unless a name ends in ``_g``.

Compute objects (``compute`` returns self; results are properties that raise
:class:`NotComputedError` before it):

* :class:`Fragments` — the fragments of one run at one strain: labels, masses, K,
  largest, M1, M2 (the largest left out), M2/M1.
* :class:`FragmentHistory` — the same at every strain of a run, in one reverse
  union–find pass; :meth:`FragmentHistory.at` evaluates any strains at once.
* :class:`RunObservables` — n_b, K, largest, M1, M2, M2/M1 on a grid, ε_k and ε_c.
* :class:`Ensemble` — many runs grouped by δ (and any other differing parameter):
  means and standard errors, ε_k(δ) and ε_c(δ) with spread, max M_av(δ).
* :class:`MassDistribution` — pooled log-binned fragment mass densities and the
  rescaled Ψ(m/⟨m⟩).

Fits (:mod:`.fits`): :func:`fit_lognormal`, :func:`fit_cutoff_powerlaw` (bootstrap
errors), :func:`compare_cutoff_powerlaw_lognormal`, :func:`fit_gamma`.

Command line (:mod:`.cli`): :func:`add_analyze_arguments`, :func:`cmd_analyze`.

The names below are imported on first use, so that a command that needs none of them
(``taichi-shrink run``) does not import scipy.stats and the fits (~0.7 s).
"""

from __future__ import annotations

__all__ = ["BeamNetwork", "RunLike", "NotComputedError", "strain_grid",
           "Fragments", "fragment_labels", "moments_without_largest",
           "FragmentHistory", "FragmentStats", "RunObservables",
           "Ensemble", "EnsembleGroup", "DEFAULT_IGNORE", "mean_sem",
           "MassDistribution", "log_bins", "pooled_fragment_masses",
           "LogNormalFit", "CutoffPowerLawFit", "LikelihoodComparison", "GammaFit",
           "fit_lognormal", "fit_cutoff_powerlaw", "compare_cutoff_powerlaw_lognormal",
           "fit_gamma", "sample_cutoff_powerlaw"]

_WHERE = {
    **dict.fromkeys(["MassDistribution", "log_bins", "pooled_fragment_masses"], "distributions"),
    **dict.fromkeys(["DEFAULT_IGNORE", "Ensemble", "EnsembleGroup", "mean_sem"], "ensemble"),
    **dict.fromkeys(["CutoffPowerLawFit", "GammaFit", "LikelihoodComparison", "LogNormalFit",
                     "compare_cutoff_powerlaw_lognormal", "fit_cutoff_powerlaw", "fit_gamma",
                     "fit_lognormal", "sample_cutoff_powerlaw"], "fits"),
    **dict.fromkeys(["Fragments", "fragment_labels", "moments_without_largest"], "fragments"),
    **dict.fromkeys(["FragmentHistory", "FragmentStats"], "history"),
    **dict.fromkeys(["BeamNetwork", "NotComputedError", "RunLike", "strain_grid"], "network"),
    "RunObservables": "observables",
}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
