"""``taichi-shrink analyze`` end to end (through add_analyze_arguments / cmd_analyze), and bad input."""

from __future__ import annotations

import argparse
import csv

import h5py
import numpy as np
import pytest

from taichi_shrink.analysis import FragmentHistory, Fragments, RunObservables
from taichi_shrink.analysis.cli import COLUMNS, add_analyze_arguments, cmd_analyze
from taichi_shrink.analysis.synthetic import square_lattice_run, synthetic_run
from taichi_shrink.errors import InputFileError, ParameterError
from taichi_shrink.runfile import write_run

REQUIRED = ("strain", "broken_fraction", "fragments", "largest", "M1", "M2", "M2_over_M1",
            "delta", "seed", "file")


def parse(argv):
    return add_analyze_arguments(argparse.ArgumentParser(prog="analyze")).parse_args(argv)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    return [str(write_run(d / f"r{k}.h5", synthetic_run(L=12, seed=k, delta=0.3 * k, until=0.05)))
            for k in (1, 2)]


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_csv_grid(runs, tmp_path, capsys):
    out = tmp_path / "stats.csv"
    assert cmd_analyze(parse([*runs, "--grid", "11", "--out", str(out)])) == 0
    assert "wrote" in capsys.readouterr().out
    rows = read_csv(out)
    assert len(rows) == 22 and tuple(rows[0]) == COLUMNS
    assert set(REQUIRED) <= set(rows[0])
    for k, path in enumerate(runs):
        mine = rows[11 * k: 11 * (k + 1)]
        obs = RunObservables(grid=11).compute(path)
        assert all(r["file"] == path for r in mine)
        assert float(mine[0]["delta"]) == pytest.approx(0.3 * (k + 1)) and int(mine[0]["seed"]) == k + 1
        np.testing.assert_allclose([float(r["strain"]) for r in mine], np.linspace(0, 0.05, 11))
        for col in ("broken_fraction", "largest", "M1", "M2", "M2_over_M1"):
            np.testing.assert_allclose([float(r[col]) for r in mine], getattr(obs, col), rtol=1e-15)
        np.testing.assert_array_equal([int(r["fragments"]) for r in mine], obs.fragments)
        assert float(mine[0]["eps_k"]) == obs.onset_strain
        assert float(mine[0]["eps_c"]) == obs.critical_strain
        # spot check against the independent Fragments object
        f = Fragments().compute(path, 0.04)
        assert int(mine[8]["fragments"]) == f.n_fragments
        assert float(mine[8]["M2"]) == pytest.approx(f.M2, rel=1e-12, abs=1e-12)


def test_csv_strains_and_include_boundary(runs, tmp_path):
    out = tmp_path / "s.csv"
    cmd_analyze(parse([runs[0], "--strains", "0,0.02, 0.045", "--include-boundary", "--out", str(out)]))
    rows = read_csv(out)
    assert [float(r["strain"]) for r in rows] == [0.0, 0.02, 0.045]
    h = FragmentHistory(include_boundary=True).compute(runs[0]).at([0.0, 0.02, 0.045])
    np.testing.assert_array_equal([int(r["fragments"]) for r in rows], h.fragments)
    n = len(np.asarray(FragmentHistory().compute(runs[0]).network.polygon_mass))
    assert float(rows[0]["largest"]) == pytest.approx(n)        # whole layer, wall included


def test_hdf5_output_readable_by_h5py(runs, tmp_path):
    out = tmp_path / "stats.h5"
    cmd_analyze(parse([*runs, "--grid", "5", "--out", str(out)]))
    with h5py.File(out, "r") as f:
        assert f.attrs["format"] == "taichi-shrink analysis"
        import importlib.metadata as md
        import taichi_shrink
        assert f.attrs["taichi_shrink_version"] == taichi_shrink.__version__     # what made the table
        assert f.attrs["scipy_version"] == md.version("scipy") and f.attrs["h5py_version"] == h5py.__version__
        s = f["stats"]
        assert set(REQUIRED) <= set(s)
        assert s["strain"].shape == (10,)
        files = [x.decode() for x in s["file"][()]]
        assert files[:5] == [runs[0]] * 5
        obs = RunObservables(grid=5).compute(runs[1])
        np.testing.assert_allclose(s["M2_over_M1"][5:], obs.M2_over_M1, rtol=1e-15)
        np.testing.assert_array_equal(s["fragments"][5:], obs.fragments)
        r = f["runs"]
        np.testing.assert_allclose(r["eps_c"][()], [RunObservables().compute(p).critical_strain for p in runs])
        np.testing.assert_array_equal(r["seed"][()], [1, 2])


# -------------------------------------------------------------------- bad input
def test_missing_run_file_named(tmp_path):
    missing = tmp_path / "nope.h5"
    with pytest.raises(InputFileError, match="nope.h5.*does not exist"):
        cmd_analyze(parse([str(missing), "--out", str(tmp_path / "o.csv")]))
    with pytest.raises(InputFileError, match="nope.h5"):
        Fragments().compute(missing, 0.01)


def test_truncated_run_file_named(runs, tmp_path):
    data = open(runs[0], "rb").read()
    bad = tmp_path / "truncated.h5"
    bad.write_bytes(data[: len(data) // 3])
    with pytest.raises(InputFileError, match="truncated.h5"):
        cmd_analyze(parse([str(bad), "--out", str(tmp_path / "o.csv")]))
    with pytest.raises(InputFileError, match="truncated.h5"):
        FragmentHistory().compute(bad)


def test_file_without_broken_at_named(tmp_path):
    p = write_run(tmp_path / "nobreaks.h5", square_lattice_run(5, {}))
    with h5py.File(p, "a") as f:
        del f["beams/broken_at"]
    with pytest.raises(InputFileError, match=r"nobreaks\.h5.*broken_at"):
        cmd_analyze(parse([str(p), "--out", str(tmp_path / "o.csv")]))
    with pytest.raises(InputFileError, match=r"nobreaks\.h5.*broken_at"):
        Fragments().compute(p, 0.0)
    # an in-memory run without it too
    r = square_lattice_run(5, {})
    del r.beams["broken_at"]
    with pytest.raises(InputFileError, match="broken_at"):
        Fragments().compute(r, 0.0)


def test_strain_outside_range_names_file_and_range(runs, tmp_path):
    for bad in ("0.06", "-0.001"):
        with pytest.raises(ParameterError, match=r"r1\.h5.*0 <= strain <= 0\.05"):
            cmd_analyze(parse([runs[0], "--strains", bad, "--out", str(tmp_path / "o.csv")]))
    with pytest.raises(ParameterError, match=r"r1\.h5.*0 <= strain <= 0\.05"):
        Fragments().compute(runs[0], 0.0500001)
    with pytest.raises(ParameterError, match=r"r1\.h5"):
        FragmentHistory().compute(runs[0]).at([0.01, 0.2])
    assert not (tmp_path / "o.csv").exists()


def test_broken_at_beyond_final_strain_is_a_bad_file(tmp_path):
    r = square_lattice_run(5, {(6, 7): 0.2}, final_strain=0.05)
    with pytest.raises(InputFileError, match="outside"):
        Fragments().compute(r, 0.01)


def test_bad_options(runs, tmp_path):
    with pytest.raises(ParameterError, match="suffix"):
        cmd_analyze(parse([runs[0], "--out", str(tmp_path / "o.txt")]))
    with pytest.raises(ParameterError, match="comma-separated"):
        cmd_analyze(parse([runs[0], "--strains", "0.01,abc", "--out", str(tmp_path / "o.csv")]))
    with pytest.raises(ParameterError, match="'grid'"):
        cmd_analyze(parse([runs[0], "--grid", "1", "--out", str(tmp_path / "o.csv")]))
    with pytest.raises(SystemExit):
        parse([runs[0], "--grid", "3", "--strains", "0.1", "--out", "x.csv"])


def test_the_command_line_imports_no_fits_and_every_analysis_name_resolves():
    """The analysis package loads its modules on first use: building the command's parser
    (every ``taichi-shrink`` command does) imports neither scipy.stats nor the fits, and
    each name of ``taichi_shrink.analysis.__all__`` is found in its module."""
    import subprocess
    import sys
    code = ("import sys, taichi_shrink.cli as c; c.build_parser(); "
            "print(sorted(m for m in ('scipy.stats', 'taichi_shrink.analysis.fits') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip().splitlines()[-1] == "[]"
    import taichi_shrink.analysis as analysis
    from taichi_shrink.analysis import fits
    for name in analysis.__all__:
        assert getattr(analysis, name) is not None, name
    assert analysis.fit_gamma is fits.fit_gamma
    assert set(dir(analysis)) >= set(analysis.__all__)
    with pytest.raises(AttributeError):
        analysis.no_such_name


def test_progress_bar_over_several_run_files_on_stderr(runs, tmp_path, capsys):
    """Several run files: a progress bar on stderr (stdout keeps only the result line);
    -q, or one file, none. The table is the same either way."""
    out, quiet = tmp_path / "a.csv", tmp_path / "b.csv"
    assert cmd_analyze(parse([*runs, "--grid", "5", "--out", str(out)])) == 0
    got = capsys.readouterr()
    assert "run files" in got.err and "2/2" in got.err and "run files" not in got.out
    assert cmd_analyze(parse([*runs, "--grid", "5", "--out", str(quiet), "-q"])) == 0
    assert "run files" not in capsys.readouterr().err
    assert out.read_bytes() == quiet.read_bytes()
    assert cmd_analyze(parse([runs[0], "--grid", "5", "--out", str(quiet)])) == 0
    assert "run files" not in capsys.readouterr().err
