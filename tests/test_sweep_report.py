"""``taichi-shrink report`` on a small sweep: every figure and the table, whose numbers are
the analysis API's for the same files."""

from __future__ import annotations

import argparse
import csv
import json
import math

import numpy as np
import pytest

from taichi_shrink.analysis import Ensemble, MassDistribution, fit_cutoff_powerlaw, fit_gamma, fit_lognormal
from taichi_shrink.sweep import read_manifest
from taichi_shrink.sweep.report import (CURVE_COLUMNS, DATA_FILES, DISTRIBUTION_COLUMNS, FIGURES,
                                        TABLE_COLUMNS, low_delta_strains)


def cli(*argv: str) -> int:
    try:
        from taichi_shrink.cli import build_parser, main
        sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
        if "report" in sub.choices and "sweep" in sub.choices:
            return main(list(argv))
    except (ImportError, StopIteration):
        pass
    from taichi_shrink.sweep.cli import main
    return main(list(argv))


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    d = tmp_path_factory.mktemp("report") / "sweep"
    rc = cli("sweep", "--L", "8", "--delta", "0,0.5,1", "--samples", "3", "--until", "0.06",
             "--strain-rate", "4", "--workers", "2", "--batch", "3", "--out", str(d), "-q")
    assert rc == 0
    return d


@pytest.fixture(scope="module")
def report(swept, tmp_path_factory):
    out = tmp_path_factory.mktemp("figures") / "figs"
    assert cli("report", str(swept), "--out", str(out)) == 0
    return out


def _eq(a, b) -> bool:
    if isinstance(a, float) and math.isnan(a):
        return b is None or (isinstance(b, float) and math.isnan(b))
    return a == b


def test_every_figure_and_the_table_are_written(report):
    from matplotlib.image import imread
    for name in FIGURES:
        png = imread(report / f"{name}.png")
        assert png.ndim == 3 and png.shape[0] > 200 and png.shape[1] > 200
        assert (report / f"{name}.pdf").read_bytes()[:5] == b"%PDF-"
    assert (report / "table.csv").stat().st_size > 0
    assert sorted(p.name for p in report.iterdir()) == sorted(
        [f"{n}.{e}" for n in FIGURES for e in ("png", "pdf")] + ["table.csv", "table.json", *DATA_FILES])


def test_table_numbers_are_the_analysis_api_numbers(swept, report):
    files = [str(swept / r["file"]) for r in read_manifest(swept)["runs"]]
    table = json.loads((report / "table.json").read_text())
    rows = table["rows"]
    assert table["columns"] == ["delta", *TABLE_COLUMNS]
    import matplotlib
    import taichi_shrink
    assert table["versions"]["taichi_shrink_version"] == taichi_shrink.__version__     # what made it
    assert table["versions"]["matplotlib_version"] == matplotlib.__version__
    with open(report / "table.csv", newline="") as fh:
        csv_rows = list(csv.DictReader(fh))
    ens = Ensemble(grid=201).compute(files)
    assert [g.delta for g in ens.groups] == [0.0, 0.5, 1.0] == [r["delta"] for r in rows]
    fitted = 0
    for g, row, crow in zip(ens.groups, rows, csv_rows):
        want = g.summary()
        eps_f = float(g.strains[-1])
        masses = MassDistribution(per_decade=5.0).compute(g.files, eps_f).masses
        ln = fit_lognormal(masses)
        cp = fit_cutoff_powerlaw(masses, n_bootstrap=200, seed=0)
        want.update(fit_strain=eps_f, n_fragments=len(masses), lognormal_mu=ln.mu, lognormal_mu_err=ln.mu_err,
                    lognormal_sigma=ln.sigma, lognormal_sigma_err=ln.sigma_err, tau=cp.tau, tau_err=cp.tau_err,
                    m_c=cp.m_c, m_c_err=cp.m_c_err, cutoff_xmin=cp.xmin)
        for k in ("delta", *TABLE_COLUMNS):
            w = want[k].item() if isinstance(want[k], np.generic) else want[k]
            assert _eq(w, row[k]), (g.delta, k, w, row[k])
            assert _eq(w, float(crow[k]) if isinstance(w, float) else type(w)(crow[k])), (k, w, crow[k])
        fitted += math.isfinite(cp.tau)
    assert fitted == 3 and all(r["n_runs"] == 3 for r in rows)
    pos = [g for g in ens.groups if g.delta > 0]
    gf = fit_gamma([g.delta for g in pos], [g.M_av_max for g in pos], [g.M_av_max_sem for g in pos])
    assert table["gamma"][0]["gamma"] == gf.gamma and table["gamma"][0]["gamma_err"] == gf.gamma_err


def test_the_figures_data_are_the_analysis_api_numbers(swept, report):
    """curves.csv holds each group's n_b, M_av, fragments and largest with their standard
    errors on the grid; distributions.csv each group's pooled p(m) at its final strain and
    the lowest delta's at the strains of Figs. 10-11: the analysis API's numbers, to the
    last digit."""
    files = [str(swept / r["file"]) for r in read_manifest(swept)["runs"]]
    ens = Ensemble(grid=201).compute(files)
    with open(report / "curves.csv", newline="") as fh:
        curves = list(csv.DictReader(fh))
    with open(report / "distributions.csv", newline="") as fh:
        dists = list(csv.DictReader(fh))
    assert list(curves[0]) == ["delta", *CURVE_COLUMNS]
    assert list(dists[0]) == ["set", "delta", *DISTRIBUTION_COLUMNS]
    assert len(curves) == 3 * 201
    for g in ens.groups:
        mine = [r for r in curves if float(r["delta"]) == g.delta]
        for col, want in (("strain", g.strains), ("n_b", g.n_b), ("n_b_sem", g.n_b_sem), ("M_av", g.M_av),
                          ("M_av_sem", g.M_av_sem), ("fragments", g.fragments_mean),
                          ("fragments_sem", g.fragments_sem), ("largest", g.largest_mean),
                          ("largest_sem", g.largest_sem)):
            np.testing.assert_array_equal([float(r[col]) for r in mine], want, err_msg=col)
        d = MassDistribution(per_decade=5.0).compute(g.files, float(g.strains[-1]))
        mine = [r for r in dists if r["set"] == "final" and float(r["delta"]) == g.delta]
        assert len(mine) == len(d.counts) > 0
        for col, want in (("m_lo", d.edges[:-1]), ("m_hi", d.edges[1:]), ("m", d.centers), ("count", d.counts),
                          ("p", d.density), ("p_err", d.density_err), ("x", d.x), ("psi", d.psi),
                          ("psi_err", d.psi_err)):
            np.testing.assert_array_equal([float(r[col]) for r in mine], want, err_msg=col)
        assert {int(r["n_fragments"]) for r in mine} == {d.n_fragments} and {int(r["n_runs"]) for r in mine} == {3}
    low = ens.groups[0]
    eps_c = low.eps_c_mean if math.isfinite(low.eps_c_mean) else low.M_av_max_strain
    past = sorted({float(r["strain"]) for r in dists if r["set"] == "past_eps_c"})
    want = [s for s in low_delta_strains(eps_c, float(low.strains[-1]))
            if MassDistribution(per_decade=5.0).compute(low.files, float(s)).n_fragments]
    np.testing.assert_array_equal(past, sorted(want))


def test_low_delta_strains_lie_past_eps_c():
    s = low_delta_strains(0.03, 0.05)
    assert np.allclose(s, [0.035, 0.04, 0.045, 0.05])
    assert list(low_delta_strains(float("nan"), 0.05)) == [0.05]


@pytest.mark.parametrize("what", ["missing", "empty", "file-out"])
def test_bad_report_input_one_line_nothing_written(swept, tmp_path, capsys, what):
    src, out = swept, tmp_path / "figs"
    if what == "missing":
        src = tmp_path / "no-such-sweep"
    elif what == "empty":
        src = tmp_path / "empty"
        src.mkdir()
    else:
        out = tmp_path / "a-file"
        out.write_text("x")
    rc = cli("report", str(src), "--out", str(out))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("taichi-shrink: error:") and "\n" not in err
    assert str(src if what != "file-out" else out) in err
    if what != "file-out":
        assert not out.exists()
    else:
        assert out.read_text() == "x"


def test_a_gamma_that_cannot_be_fitted_says_which_delta_entered(swept, tmp_path, caplog):
    """With delta = 0 and one delta > 0 left, gamma cannot be fitted (delta = 0 cannot enter
    a power law): the report still draws, and its note names the delta that entered."""
    import shutil
    d = tmp_path / "sweep"
    shutil.copytree(swept, d)
    for f in d.glob("delta=1.000_*.h5"):
        f.unlink()
    with caplog.at_level("WARNING", logger="taichi_shrink"):
        assert cli("report", str(d), "--out", str(tmp_path / "figs")) == 0
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "no fit of gamma" in said and "those > 0 with max M_av > 0 enter: 0.5)" in said, said


def test_report_shows_its_progress_on_stderr(swept, tmp_path, capsys):
    """A progress bar over the run files on stderr while they are read; -q: none."""
    assert cli("report", str(swept), "--out", str(tmp_path / "a"), "--bootstrap", "0") == 0
    assert "9/9" in capsys.readouterr().err
    assert cli("report", str(swept), "--out", str(tmp_path / "b"), "--bootstrap", "0", "-q") == 0
    assert "9/9" not in capsys.readouterr().err
