"""Bad parameters and input files found by the error-handling audit: each stops with one
line naming the parameter or file, the value and what is allowed (exit status 2), before
Taichi starts where it can; and the record interval that used to loop forever."""

import math
import subprocess
import sys

import numpy as np
import pytest

from taichi_shrink import ParameterError, Params, load_params
from taichi_shrink.cli import main
from taichi_shrink.errors import InputFileError
from taichi_shrink.lattice import load_seeds
from taichi_shrink.params import EDGE_TOL_MAX, MAX_THREADS, PARAM_DOCS, build_params, config_sources
from taichi_shrink.runtime import cores
from workers import THREADS


def _run(capsys, tmp_path, *argv):
    """``taichi-shrink run`` on a tiny layer, in process: (exit status, stderr)."""
    rc = main(["run", "--L", "6", "--until", "0.002", "--threads", str(THREADS), *argv,
               "--out", str(tmp_path / "r.h5"), "-q"])
    return rc, capsys.readouterr().err.strip()


def _one_line(err: str, *words: str) -> None:
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err


# ------------------------------------------------------------------------ threads (#1)
def test_threads_have_an_upper_bound_of_max_256_or_4_per_core():
    assert MAX_THREADS == max(256, 4 * cores())
    assert Params(threads=MAX_THREADS).threads == MAX_THREADS
    with pytest.raises(ParameterError) as exc:
        Params(threads=MAX_THREADS + 1)
    _one_line(str(exc.value), "'threads'", str(MAX_THREADS + 1), f"0 <= threads <= {MAX_THREADS}",
              "max(256, 4 x the", "cores")


def test_huge_threads_are_refused_before_taichi_starts(tmp_path, capsys):
    """No ti_f64 fixture: the refusal comes before any thread is started."""
    rc, err = _run(capsys, tmp_path, "--threads", "100000")
    assert rc == 2
    _one_line(err, "'threads' = 100000", "is out of range", f"0 <= threads <= {MAX_THREADS}")
    assert not (tmp_path / "r.h5").exists()
    assert main(["bench", "--L", "8", "--steps", "10", "--warmup", "0", "--threads", "100000"]) == 2
    out, err = capsys.readouterr()
    _one_line(err.strip(), "'threads' = 100000", f"<= {MAX_THREADS}")
    assert out == ""


def test_runtime_init_refuses_too_many_threads_and_keeps_the_runtime():
    import taichi_shrink.runtime as runtime
    before = runtime.current()
    with pytest.raises(ParameterError) as exc:
        runtime.init(threads=100000)
    _one_line(str(exc.value), "'threads' = 100000", f"0 <= threads <= {MAX_THREADS}")
    assert runtime.current() == before


def test_help_states_the_bounds_of_threads_and_edge_tol(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"at most max(256, 4 x those cores) = {MAX_THREADS}" in text
    assert f"0 <= edge_tol <= {EDGE_TOL_MAX:g}" in text
    assert PARAM_DOCS["threads"]["hi"] == MAX_THREADS and PARAM_DOCS["edge_tol"]["hi"] == EDGE_TOL_MAX


# ------------------------------------------------------------------------ edge_tol (#9)
@pytest.mark.parametrize("value", ["1.5", "10", "0.11"])
def test_edge_tol_beyond_a_tolerance_is_refused(tmp_path, capsys, value):
    rc, err = _run(capsys, tmp_path, "--edge-tol", value)
    assert rc == 2
    _one_line(err, "'edge_tol'", value, "0 <= edge_tol <= 0.1", "degenerate Voronoi edges")
    assert not (tmp_path / "r.h5").exists()


def test_edge_tol_up_to_its_bound_is_allowed():
    assert Params(edge_tol=0.1).edge_tol == 0.1 and Params(edge_tol=0.0).edge_tol == 0.0


# ------------------------------------------------------------------------ record_every (#6)
def _next_record_by_counting(strain: float, every: float, done: int) -> tuple[int, float]:
    """What the history's counter did before: one record at a time."""
    k, nxt = done, done * every
    while nxt <= strain:
        k += 1
        nxt = k * every
    return k, nxt


def test_next_record_is_the_counters_result_bit_for_bit():
    from taichi_shrink.simulation import _next_record
    rng = np.random.default_rng(0)
    for _ in range(3000):
        every = float(10.0 ** rng.uniform(-7, -1)) * float(rng.choice([1.0, 1.3, 2.5, 7.77]))
        per_step = float(10.0 ** rng.uniform(-8, -4))
        strain = int(rng.integers(0, 5000)) * per_step + float(rng.choice([0.0, 1e-12]))
        done = int(strain / every * rng.uniform(0.0, 1.0))      # an earlier record index
        if done * every > strain:                       # the caller only asks once it is passed
            continue
        assert _next_record(strain, every, done) == _next_record_by_counting(strain, every, done)
    # exact multiples: strain = k * every lands on a record, and the next one follows it
    for every in (2e-4, 1e-3, 3.3e-4, 1e-6):
        for k in (1, 7, 250):
            s = k * every
            assert _next_record(s, every, k) == _next_record_by_counting(s, every, k)
            assert _next_record(s, every, 0) == _next_record_by_counting(s, every, 0)


def test_a_tiny_record_every_gives_the_next_strain_at_once():
    from taichi_shrink.simulation import _next_record
    for every in (1e-300, 5e-324, 1e-20):
        k, nxt = _next_record(0.005, every, 1)
        assert nxt > 0.005 and nxt == math.nextafter(0.005, math.inf) and k == 1


def test_a_record_every_below_one_step_records_every_step(ti_f64, caplog):
    from taichi_shrink.simulation import simulate
    p = Params(L=6, until=0.002, record_every=1e-300, threads=THREADS)
    with caplog.at_level("WARNING", logger="taichi_shrink.simulation"):
        res = simulate(p)
    steps = res.data.history["step"]
    np.testing.assert_array_equal(steps, np.arange(res.steps + 1))
    said = [r.getMessage() for r in caplog.records]
    assert any("'record_every' = 1e-300" in m and "every step" in m for m in said), said


# ------------------------------------------------------------------------ seeds (#7a, #10, #11, #13)
def test_seeds_of_strings_are_refused_in_one_line(ti_f64, tmp_path, capsys):
    f = tmp_path / "str.npy"
    np.save(f, np.array([["a", "b"], ["a", "b"]]))
    with pytest.raises(InputFileError) as exc:
        load_seeds(f, 8)
    _one_line(str(exc.value), str(f), "non-numeric values", "<U1", "N x 2 numbers")
    rc, err = _run(capsys, tmp_path, "--seeds", str(f))
    assert rc == 2
    _one_line(err, "seeds file", "non-numeric")
    assert not (tmp_path / "r.h5").exists()


def test_seeds_of_complex_numbers_are_refused(tmp_path):
    f = tmp_path / "complex.npy"
    np.save(f, np.array([[1.5 + 1j, 2.5], [3.5, 4.5]]))
    with pytest.raises(InputFileError) as exc:
        load_seeds(f, 8)
    _one_line(str(exc.value), str(f), "complex values", "complex128", "real numbers")


def test_seeds_of_booleans_and_records_are_refused(tmp_path):
    f = tmp_path / "bool.npy"
    np.save(f, np.ones((3, 2), dtype=bool))
    with pytest.raises(InputFileError, match="non-numeric values"):
        load_seeds(f, 8)
    g = tmp_path / "rec.npy"
    np.save(g, np.zeros(3, dtype=[("x", "f8"), ("y", "f8")]))
    with pytest.raises(InputFileError, match="non-numeric values"):
        load_seeds(g, 8)


def test_integer_and_f32_seeds_still_load(tmp_path):
    f = tmp_path / "int.npy"
    np.save(f, np.array([[1, 1], [3, 2], [2, 5]], dtype=np.int32))
    pts = load_seeds(f, 8)
    assert pts.dtype == np.float64 and pts.tolist() == [[1, 1], [3, 2], [2, 5]]
    g = tmp_path / "f32.npy"
    np.save(g, np.array([[1.5, 1.25], [3.5, 2.5]], dtype=np.float32))
    assert load_seeds(g, 8).tolist() == [[1.5, 1.25], [3.5, 2.5]]


def test_a_directory_as_seeds_file_is_called_a_directory(ti_f64, tmp_path, capsys):
    d = tmp_path / "dir.npy"
    d.mkdir()
    with pytest.raises(InputFileError) as exc:
        load_seeds(d, 8)
    _one_line(str(exc.value), str(d), "is a directory, not a file")
    assert "does not exist" not in str(exc.value)
    rc, err = _run(capsys, tmp_path, "--seeds", str(d))
    assert rc == 2
    _one_line(err, "is a directory")


def test_a_missing_relative_seeds_file_names_the_folder_it_was_looked_for_in(ti_f64, tmp_path, monkeypatch, capsys):
    """A relative seeds path (here in a config file) is taken from the current folder; the
    message says which folder that is."""
    conf = tmp_path / "conf"
    conf.mkdir()
    np.save(conf / "s.npy", np.array([[1.5, 1.5], [3.5, 2.5], [2.5, 4.5]]))   # beside the config: not used
    cfg = conf / "c.toml"
    cfg.write_text('seeds = "s.npy"\n')
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    rc, err = _run(capsys, tmp_path, "--config", str(cfg))
    assert rc == 2
    _one_line(err, "seeds file 's.npy' does not exist in", repr(str(work)), "current folder")
    assert not (tmp_path / "r.h5").exists()
    with pytest.raises(InputFileError) as exc:     # an absolute path: the message as before
        load_seeds(work / "none.npy", 8)
    assert str(exc.value) == f"seeds file {str(work / 'none.npy')!r} does not exist"


# ------------------------------------------------------------------------ config files (#7b, #10, #11)
def test_a_config_file_that_is_not_utf8_is_refused_in_one_line(tmp_path, capsys):
    cfg = tmp_path / "badutf.toml"
    cfg.write_bytes(b"\xff\xfeL = 8\n")
    with pytest.raises(ParameterError) as exc:
        load_params(cfg)
    _one_line(str(exc.value), str(cfg), "not UTF-8 text", "0xff", "position 0", "TOML files are UTF-8")
    rc, err = _run(capsys, tmp_path, "--config", str(cfg))
    assert rc == 2
    _one_line(err, "config file", "not UTF-8")
    assert not (tmp_path / "r.h5").exists()


def test_a_config_file_run_as_a_subprocess_has_no_traceback(tmp_path):
    cfg = tmp_path / "badutf.toml"
    cfg.write_bytes(b"L = 8\n\xe9\n")
    r = subprocess.run([sys.executable, "-m", "taichi_shrink", "run", "--config", str(cfg), "--out",
                        str(tmp_path / "r.h5")], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    _one_line(r.stderr.strip(), "not UTF-8 text", "0xe9", "position 6")
    assert not (tmp_path / "r.h5").exists()


def test_one_key_in_two_spellings_is_refused_naming_both(tmp_path, capsys):
    cfg = tmp_path / "dup.toml"
    cfg.write_text("strain-rate = 0.5\nstrain_rate = 0.6\n")
    with pytest.raises(ParameterError) as exc:
        load_params(cfg)
    _one_line(str(exc.value), str(cfg), "'strain-rate'", "'strain_rate'", "twice")
    rc, err = _run(capsys, tmp_path, "--config", str(cfg))
    assert rc == 2
    _one_line(err, "'strain-rate'", "'strain_rate'", "twice")
    assert not (tmp_path / "r.h5").exists()


def test_a_range_error_of_a_config_value_names_the_file(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("L = 8\ndelta = 2\n")
    with pytest.raises(ParameterError) as exc:
        load_params(cfg)
    assert str(exc.value) == (f"config file {str(cfg)!r}: parameter 'delta' = 2.0 is out of range; "
                              f"allowed: 0 <= delta <= 1")
    # overridden: the file's value is not used, and a bad override is not the file's
    assert load_params(cfg, delta=0.5).delta == 0.5
    with pytest.raises(ParameterError) as exc:
        load_params(cfg, delta=3)
    assert str(exc.value).startswith("parameter 'delta' = 3.0 is out of range")
    # and the same for a caller that merged the file's values with its own
    with pytest.raises(ParameterError) as exc:
        build_params({"L": -3, "delta": 0.1}, config_sources(cfg, ["L"]))
    assert str(exc.value) == f"config file {str(cfg)!r}: parameter 'L' = -3 is out of range; allowed: 3 <= L"


def test_the_command_line_names_the_config_file_of_a_refused_value(tmp_path, capsys):
    """run --config: a refused value of the file is named with the file; one of the
    command line is not, and the command line's value replaces the file's."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("L = 8\ndelta = 2\n")
    out = tmp_path / "r.h5"
    assert main(["run", "--config", str(cfg), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == (f"taichi-shrink: error: config file {str(cfg)!r}: parameter 'delta' = 2.0 is out of "
                   f"range; allowed: 0 <= delta <= 1")
    assert main(["run", "--config", str(cfg), "--delta", "3", "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == "taichi-shrink: error: parameter 'delta' = 3.0 is out of range; allowed: 0 <= delta <= 1"
    assert not out.exists()


# ------------------------------------------------------------------------ the integrator's bound (#10)
def test_verlet_instability_names_verlet_and_its_bound(ti_f64, tmp_path, capsys):
    rc = main(["run", "--L", "8", "--until", "0.005", "--threads", str(THREADS), "--dt", "6e-5",
               "--integrator", "verlet", "--out", str(tmp_path / "r.h5"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 2
    _one_line(err, "numerical instability", "velocity Verlet needs omega*dt < sqrt(4 - 2 gamma*dt) = 1.26",
              "2 undamped")
    assert "Gear" not in err
    assert not (tmp_path / "r.h5").exists()


def test_verlet_time_step_warning_uses_verlets_bound(ti_f64, caplog):
    from taichi_shrink.simulation import Simulation, stable_omega_dt
    assert stable_omega_dt("verlet", 0.0)[0] == 2.0 and stable_omega_dt("gear5", 0.3)[0] == 0.5
    p = Params(L=6, integrator="verlet", threads=THREADS)
    for dt, warns in ((1e-5, False), (4e-5, True)):        # omega_max*dt ~ 0.6 and ~ 2.5
        caplog.clear()
        with caplog.at_level("WARNING", logger="taichi_shrink.simulation"):
            Simulation(p.replace(dt=dt))
        said = [r.getMessage() for r in caplog.records if "omega_max * dt" in r.getMessage()]
        assert bool(said) == warns, (dt, said)
        assert all("velocity Verlet" in m and "Gear" not in m for m in said), said
