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
"""

from __future__ import annotations

from .distributions import MassDistribution, log_bins, pooled_fragment_masses
from .ensemble import DEFAULT_IGNORE, Ensemble, EnsembleGroup, mean_sem
from .fits import (CutoffPowerLawFit, GammaFit, LikelihoodComparison, LogNormalFit,
                   compare_cutoff_powerlaw_lognormal, fit_cutoff_powerlaw, fit_gamma,
                   fit_lognormal, sample_cutoff_powerlaw)
from .fragments import Fragments, fragment_labels, moments_without_largest
from .history import FragmentHistory, FragmentStats
from .network import BeamNetwork, NotComputedError, RunLike, strain_grid
from .observables import RunObservables

__all__ = ["BeamNetwork", "RunLike", "NotComputedError", "strain_grid",
           "Fragments", "fragment_labels", "moments_without_largest",
           "FragmentHistory", "FragmentStats", "RunObservables",
           "Ensemble", "EnsembleGroup", "DEFAULT_IGNORE", "mean_sem",
           "MassDistribution", "log_bins", "pooled_fragment_masses",
           "LogNormalFit", "CutoffPowerLawFit", "LikelihoodComparison", "GammaFit",
           "fit_lognormal", "fit_cutoff_powerlaw", "compare_cutoff_powerlaw_lognormal",
           "fit_gamma", "sample_cutoff_powerlaw"]
