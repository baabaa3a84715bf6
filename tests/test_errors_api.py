"""Bad input to the analysis API (taichi_shrink.analysis) stops with a package error that
names the parameter, the value and what is allowed, never a raw TypeError/ValueError from
deep inside or a silent NaN. No Taichi: every run here is a synthetic run file."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from taichi_shrink.analysis import (Ensemble, FragmentHistory, Fragments, MassDistribution,
                                    NotComputedError, RunObservables, log_bins,
                                    pooled_fragment_masses)
from taichi_shrink.analysis import fits
from taichi_shrink.analysis.synthetic import square_lattice_run
from taichi_shrink.errors import ParameterError, TaichiShrinkError
from taichi_shrink.runfile import write_run


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    run = square_lattice_run(4, {(5, 6): 0.01, (5, 9): 0.02}, final_strain=0.05)
    return write_run(tmp_path_factory.mktemp("api") / "r.h5", run)


MASSES = np.random.default_rng(0).lognormal(0.0, 1.0, 40)


# ------------------------------------------------------------------- strains
@pytest.mark.parametrize("strain", ["abc", 1j, None])
def test_fragments_refuse_a_strain_that_is_not_a_number(run_file, strain):
    with pytest.raises(ParameterError, match=r"parameter 'strain' = .* is not a number; allowed: a strain"):
        Fragments().compute(run_file, strain)


def test_a_numeric_string_is_still_read_as_a_strain(run_file):
    assert Fragments().compute(run_file, "0.02").strain == 0.02      # as before the checks


def test_history_at_refuses_a_list_with_a_non_number(run_file):
    h = FragmentHistory().compute(run_file)
    with pytest.raises(ParameterError, match=r"parameter 'strain' = \[0.01, 'a'\] is not a number"):
        h.at([0.01, "a"])
    assert h.at([0.01]).fragments[0] >= 1          # valid input still works


def test_strain_beyond_the_run_still_names_the_range(run_file):
    with pytest.raises(ParameterError, match=r"'strain' = 1 is outside .* allowed: 0 <= strain <= 0.05"):
        Fragments().compute(run_file, 1.0)


@pytest.mark.parametrize("cls", [RunObservables, Ensemble])
@pytest.mark.parametrize("strains, words", [("abc", "is not a number"), ([], "is empty"),
                                            ([0.01, -1.0], "holds -1"), ([np.nan], "holds nan")])
def test_explicit_strains_are_checked_when_given(cls, strains, words):
    with pytest.raises(ParameterError, match=rf"parameter 'strains'.*{words}.*allowed"):
        cls(strains=strains)


# --------------------------------------------------------------------- flags
@pytest.mark.parametrize("make", [lambda v: Fragments(include_boundary=v),
                                  lambda v: FragmentHistory(include_boundary=v),
                                  lambda v: RunObservables(include_boundary=v),
                                  lambda v: Ensemble(include_boundary=v),
                                  lambda v: MassDistribution(exclude_largest=v)])
def test_switches_refuse_strings(make):
    with pytest.raises(ParameterError, match=r"= 'no' is not allowed; allowed: True or False"):
        make("no")
    make(True), make(False), make(np.bool_(True))


# ------------------------------------------------------------------- ensembles
def test_ensemble_ignore_must_be_names():
    with pytest.raises(ParameterError, match=r"parameter 'ignore' = 'seed' is not allowed; allowed: a list"):
        Ensemble(ignore="seed")
    with pytest.raises(ParameterError, match=r"parameter 'ignore' = 5"):
        Ensemble(ignore=5)


@pytest.mark.parametrize("runs", [None, 5])
def test_ensemble_refuses_runs_that_are_not_a_list(runs):
    with pytest.raises(ParameterError, match=r"parameter 'runs' = .* an ensemble needs a run file path or a list"):
        Ensemble().compute(runs)


def test_ensemble_of_one_path_is_an_ensemble_of_one(run_file):
    one = Ensemble(grid=11).compute(run_file)
    assert [g.n_runs for g in one.groups] == [1]
    assert np.array_equal(one.groups[0].M_av, Ensemble(grid=11).compute([run_file]).groups[0].M_av)
    one = Ensemble(grid=11).compute(str(run_file))
    assert [g.n_runs for g in one.groups] == [1]


def test_not_computed_is_a_package_error():
    with pytest.raises(TaichiShrinkError, match=r"Fragments.M1 is not available before Fragments.compute"):
        Fragments().M1
    assert issubclass(NotComputedError, RuntimeError)        # as before


# ------------------------------------------------------------ distributions
@pytest.mark.parametrize("per_decade", [0, -1.0, float("nan"), "x", True])
def test_mass_distribution_checks_per_decade_at_once(per_decade):
    with pytest.raises(ParameterError, match=r"parameter 'per_decade' = .* is out of range; allowed: > 0"):
        MassDistribution(per_decade=per_decade)


@pytest.mark.parametrize("edges", [[1.0], [3.0, 2.0, 1.0], [0.0, 1.0, 2.0], "abc", [1.0, np.inf]])
def test_mass_distribution_checks_edges(edges):
    with pytest.raises(ParameterError, match=r"parameter 'edges' = .* allowed: two or more finite bin edges > 0"):
        MassDistribution(edges=edges)


@pytest.mark.parametrize("masses", [[np.nan, 1.0], [-1.0, 2.0], [np.inf, 1.0], ["a"]])
def test_mass_distribution_refuses_bad_masses(masses):
    with pytest.raises(ParameterError, match=r"parameter 'masses' (holds (nan|-1|inf);|= \[.a.\] is not allowed;) allowed: .*fragment masses"):
        MassDistribution().compute_from_masses(masses)


@pytest.mark.parametrize("n", [-1, "x", 1.5])
def test_mass_distribution_refuses_bad_sample_counts(n):
    with pytest.raises(ParameterError, match=r"parameter 'n_samples' = .* allowed: an integer >= 0"):
        MassDistribution().compute_from_masses([1.0, 2.0], n_samples=n)


def test_mass_distribution_needs_runs():
    with pytest.raises(ParameterError, match=r"a mass distribution needs at least one run file; got none"):
        MassDistribution().compute([], 0.01)
    with pytest.raises(ParameterError, match=r"parameter 'runs' = 5 .* a mass distribution needs"):
        MassDistribution().compute(5, 0.01)
    with pytest.raises(ParameterError, match=r"parameter 'runs' = None"):
        pooled_fragment_masses(None, 0.01)


def test_mass_distribution_without_fragments_says_so(caplog):
    with caplog.at_level(logging.WARNING, logger="taichi_shrink.analysis.distributions"):
        d = MassDistribution().compute_from_masses([])
    assert d.n_fragments == 0 and np.isnan(d.mean_mass)
    assert "no fragments to bin" in caplog.text


@pytest.mark.parametrize("args", [(1, 10, float("nan")), (1, 10, "x"), ("a", 10), (True, 10)])
def test_log_bins_refuse_non_numbers(args):
    with pytest.raises(ParameterError, match=r"log bins need|parameter 'per_decade'"):
        log_bins(*args)


# ------------------------------------------------------------------------ fits
@pytest.mark.parametrize("fit", [fits.fit_lognormal, fits.fit_cutoff_powerlaw])
@pytest.mark.parametrize("n_bootstrap", [-1, 2.5, None, True, "x"])
def test_fits_refuse_bad_bootstrap_counts(fit, n_bootstrap):
    with pytest.raises(ParameterError, match=r"parameter 'n_bootstrap' = .* allowed: an integer >= 0"):
        fit(MASSES, 0.01, n_bootstrap=n_bootstrap)


@pytest.mark.parametrize("seed", [-1, "x", 1.5])
def test_fits_refuse_bad_seeds(seed):
    with pytest.raises(ParameterError, match=r"parameter 'seed' = .* allowed: an integer >= 0"):
        fits.fit_cutoff_powerlaw(MASSES, n_bootstrap=2, seed=seed)


def test_fits_refuse_masses_that_are_not_numbers():
    with pytest.raises(ParameterError, match=r"parameter 'masses' must hold finite positive values, got \['a'\]"):
        fits.fit_lognormal(["a"])


@pytest.mark.parametrize("xmin", [[1.0], True, object()])
def test_fits_refuse_an_xmin_that_is_not_a_number(xmin):
    with pytest.raises(ParameterError, match=r"parameter 'xmin' = .* give a number, None or 'clauset'"):
        fits.fit_cutoff_powerlaw(MASSES, xmin)


def test_clauset_cutoff_on_too_few_masses():
    with pytest.raises(ParameterError, match=r"only 0 values given; xmin = 'clauset' .* at least 10"):
        fits.fit_cutoff_powerlaw([], xmin="clauset")


@pytest.mark.parametrize("fit", [lambda m: fits.fit_lognormal(m), lambda m: fits.fit_lognormal(m, 1.0),
                                 lambda m: fits.fit_cutoff_powerlaw(m, n_bootstrap=0)])
def test_fits_refuse_equal_masses(fit):
    with pytest.raises(ParameterError, match=r"all 12 values fitted equal 2; .* needs at least 2 different values"):
        fit([2.0] * 12)


@pytest.mark.parametrize("significance", [0, 1, 2, -1, "x"])
def test_comparison_checks_its_significance(significance):
    with pytest.raises(ParameterError, match=r"parameter 'significance' = .* allowed: 0 < significance < 1"):
        fits.compare_cutoff_powerlaw_lognormal(MASSES, significance=significance)


def test_gamma_fit_refuses_non_numbers():
    with pytest.raises(ParameterError, match=r"parameters 'delta' = \['a', 0.2, 0.3\] and 'M_max' .* must hold numbers"):
        fits.fit_gamma(["a", 0.2, 0.3], [3.0, 2.0, 1.0])
    with pytest.raises(ParameterError, match=r"parameter 'M_max_err' = \['x'\] must hold one finite value"):
        fits.fit_gamma([0.1, 0.2], [3.0, 2.0], ["x"])


@pytest.mark.parametrize("args, name", [((-1, 1.5, 10.0), "n"), ((2.5, 1.5, 10.0), "n"),
                                        ((5, 1.5, 0.0), "m_c"), ((5, 1.5, -1.0), "m_c"),
                                        ((5, float("nan"), 10.0), "tau"), ((5, 1.5, 10.0, 0.0), "xmin")])
def test_sampling_refuses_bad_parameters(args, name):
    # m_c = 0 used to loop for ever, n = 0 to fail inside numpy
    with pytest.raises(ParameterError, match=rf"parameter '{name}' = .* is out of range; allowed"):
        fits.sample_cutoff_powerlaw(*args)


def test_sampling_nothing_gives_an_empty_array():
    assert fits.sample_cutoff_powerlaw(0, 1.5, 10.0).shape == (0,)


# ------------------------------------------------- parameters, simulations, run files, sweeps
# These stop before Taichi starts or a lattice is built: the checks come first.
def test_params_refuse_unknown_keywords_and_positional_values():
    from taichi_shrink import Params
    with pytest.raises(ParameterError, match=r"^unknown parameter 'foo'; known parameters: L, a, "):
        Params(L=10, foo=1)
    with pytest.raises(ParameterError, match=r"Params takes its parameters as keywords.*got 1 positional"):
        Params({"L": 10})
    import dataclasses
    import pickle
    p = Params(L=10, delta=0.2)                    # the dataclass's own paths still work
    assert dataclasses.replace(p, delta=0.5).delta == 0.5 and pickle.loads(pickle.dumps(p)) == p


@pytest.mark.parametrize("call, words", [
    ("load_params(123)", "parameter 'config' = 123 must be a file path"),
    ("read_run(123)", "parameter 'path' = 123 must be a run file's path"),
    ("read_run(None)", "parameter 'path' = None must be a run file's path"),
    ("build_lattice({'L': 5})", "parameter 'params' = {'L': 5} must be a taichi_shrink.Params"),
    ("simulate({'L': 6})", "parameter 'params' = {'L': 6} must be a taichi_shrink.Params"),
    ("simulate_batch(None)", "parameter 'params' = None must be a taichi_shrink.Params or a list of them"),
    ("simulate_batch([Params(L=6), {'L': 6}])", "parameter 'params' holds {'L': 6} at position 1"),
    ("Simulation(5)", "parameter 'params' = 5 must be a taichi_shrink.Params or a list"),
    ("simulate(Params(L=6), out=123)", "parameter 'out' = 123 must be a run file's path"),
    ("run_sweep(None, 'runs')", "parameter 'spec' = None must be a taichi_shrink.sweep.SweepSpec"),
    ("make_report(123, 'figs')", "parameter 'directory' = 123 must be a folder"),
])
def test_api_entry_points_name_an_argument_of_the_wrong_kind(tmp_path, monkeypatch, call, words):
    from taichi_shrink import Params, build_lattice, load_params, read_run   # noqa: F401 (used by eval)
    from taichi_shrink.simulation import Simulation, simulate, simulate_batch  # noqa: F401
    from taichi_shrink.sweep import make_report, run_sweep  # noqa: F401
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParameterError) as exc:
        eval(call)
    assert words in str(exc.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs, words", [
    ({"snapshot_at": 0.0005}, "parameter 'snapshot_at' = 0.0005 must be a list of strains"),
    ({"snapshot_at": ["x"]}, "parameter 'snapshot_at' holds 'x'; each strain must be a number"),
    ({"observers": 5}, "parameter 'observers' = 5 must be a list of observers"),
    ({"checkpoint_every": 0.0005}, "parameter 'checkpoint_every' = 0.0005 needs a checkpoint file"),
    ({"checkpoint_every": 0.5, "checkpoint": "c.npz"},
     "parameter 'checkpoint_every' = 0.5 is out of range; allowed: a strain interval, 0 < checkpoint_every "
     "< until = 0.001"),
])
def test_simulate_names_a_run_option_of_the_wrong_kind(tmp_path, monkeypatch, kwargs, words):
    """... before a lattice is built or Taichi starts (no ti fixture here)."""
    from taichi_shrink import Params
    from taichi_shrink.simulation import simulate
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParameterError) as exc:
        simulate(Params(L=6, until=0.001, threads=1), **kwargs)
    assert words in str(exc.value)
    assert list(tmp_path.iterdir()) == []
