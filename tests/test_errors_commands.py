"""Bad input to analyze, render, run, demo and bench (the audit of the command line's error
handling): each stops with one line naming the option or file, the value and what is
allowed (exit status 2), before anything is read or written where that matters."""

import json
import os

import h5py
import numpy as np
import pytest

from taichi_shrink.analysis.synthetic import synthetic_run
from taichi_shrink.cli import main
from taichi_shrink.runfile import write_run


def fails(argv, capsys, *words):
    """Run the command line in-process: it must exit 2 with one line holding ``words``."""
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


@pytest.fixture(scope="module")
def run_path(tmp_path_factory):
    """A tiny synthetic run file (L = 6, final strain 0.005, one time step = 1e-4 of strain)."""
    d = tmp_path_factory.mktemp("runs")
    return write_run(d / "run.h5", synthetic_run(L=6, until=0.005, strain_rate=50.0, strain_step=1e-4))


def copy_run(run_path, dest):
    dest.write_bytes(run_path.read_bytes())
    return dest


# ------------------------------------------------------------------ analyze (#2, #3)
def test_analyze_refuses_an_out_that_is_one_of_its_run_files(run_path, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    inp = copy_run(run_path, tmp_path / "in.h5")
    before = inp.read_bytes()
    os.symlink(inp, tmp_path / "link.h5")
    os.link(inp, tmp_path / "hard.h5")
    for out in ("in.h5", str(inp), "link.h5", "hard.h5", "./sub/../in.h5"):
        fails(["analyze", "-q", "in.h5", "--grid", "3", "--out", out], capsys,
              "option '--out'", repr(out), "is one of the run files to analyse", "give another file name")
    # also where it is the second of several
    fails(["analyze", "-q", run_path, "in.h5", "--out", "link.h5"], capsys, "'--out' = 'link.h5'")
    assert inp.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hard.h5", "in.h5", "link.h5"]


def test_analyze_grid_has_an_upper_bound_checked_first(run_path, tmp_path, capsys):
    out = tmp_path / "sub" / "s.csv"
    for grid in ("100000000000", "100001"):
        fails(["analyze", "-q", run_path, "--grid", grid, "--out", out], capsys,
              f"'grid' = {grid}", "is out of range", "2 <= grid <= 100000")
    fails(["analyze", "-q", tmp_path / "missing.h5", "--grid", "100000000000", "--out", out], capsys, "'grid'")
    assert not (tmp_path / "sub").exists()
    with pytest.raises(SystemExit):
        main(["analyze", "--help"])
    assert "2 <= N <= 100000" in " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("strains", ["0.001,,0.002", "0.001,0.002,", ",0.001", "0.001, ,0.002"])
def test_analyze_strains_with_an_empty_item_are_refused(run_path, tmp_path, capsys, strains):
    out = tmp_path / "s.csv"
    fails(["analyze", "-q", run_path, "--strains", strains, "--out", out], capsys,
          "'strains'", repr(strains), "an empty item", "comma-separated list of finite numbers")
    assert not out.exists()


@pytest.mark.parametrize("strains", ["0.001,inf", "nan", "0.001,-inf"])
def test_analyze_strains_must_be_finite(run_path, tmp_path, capsys, strains):
    out = tmp_path / "s.csv"
    fails(["analyze", "-q", run_path, "--strains", strains, "--out", out], capsys, "'strains'", "finite")
    assert not out.exists()


def test_analyze_strains_with_spaces_still_work(run_path, tmp_path, capsys):
    out = tmp_path / "s.csv"
    assert main(["analyze", "-q", str(run_path), "--strains", " 0.001, 0.002", "--out", str(out)]) == 0
    assert "2 rows" in capsys.readouterr().out


# ------------------------------------------------------------------ render movie frames (#5)
def test_render_movie_of_too_many_frames_is_refused(run_path, tmp_path, capsys):
    """A run file that does not tell its time step: a movie of more than MAX_MOVIE_FRAMES
    frames is refused before anything is drawn."""
    bare = copy_run(run_path, tmp_path / "bare.h5")
    with h5py.File(bare, "a") as f:
        params = json.loads(f.attrs["params"])
        del params["dt"]
        f.attrs["params"] = json.dumps(params)
    out = tmp_path / "m.mp4"
    for fe, count in (("1e-09", "5,000,001"), ("1e-300", "about 5e+297")):
        fails(["render", "-q", bare, "--out", out, "--frame-every", fe], capsys,
              f"option '--frame-every' = {float(fe)!r}", f"{count} frames", "at most 1,000,000 frames",
              "frame_every >= final strain / 1,000,000 = 5e-09", "bare.h5")
    assert list(tmp_path.iterdir()) == [bare]


def test_render_movie_has_at_most_one_frame_per_time_step(ti_f64, run_path, tmp_path, caplog):
    """As ``run --movie``: frames finer than one time step (1e-4 of strain here) would repeat
    the same picture, so a tiny --frame-every gives one frame per step, with a warning."""
    import imageio.v2 as iio2
    out = tmp_path / "m.mp4"
    with caplog.at_level("WARNING", logger="taichi_shrink"):
        assert main(["render", "-q", str(run_path), "--out", str(out), "--frame-every", "1e-9",
                     "--width", "64"]) == 0
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "'frame_every' = 1e-09 is less than the strain of one time step" in said, said
    assert "one frame per time step, every 0.0001" in said, said
    reader = iio2.get_reader(out, format="FFMPEG")
    try:
        assert sum(1 for _ in reader) == 51
    finally:
        reader.close()


def test_render_movie_of_many_frames_is_warned_about(run_path, tmp_path, caplog, monkeypatch):
    """Above MANY_FRAMES frames, the warning of ``run --movie``; stopped before drawing."""
    import taichi_shrink.runtime as runtime
    from taichi_shrink.viz import movie

    def stop(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(movie, "MANY_FRAMES", 20)
    monkeypatch.setattr(runtime, "current", lambda: None)
    monkeypatch.setattr(runtime, "init", stop)
    with caplog.at_level("WARNING", logger="taichi_shrink"):
        assert main(["render", "-q", str(run_path), "--out", str(tmp_path / "m.mp4"), "--frame-every",
                     "1e-4"]) == 130
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "'frame_every' = 0.0001 gives a movie of 51 frames to strain 0.005" in said, said
    assert "one time step" not in said, said
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ bench (#8)
def test_bench_batch_is_checked_against_the_memory(capsys, monkeypatch):
    import taichi_shrink.lattice as lattice
    import taichi_shrink.runtime as runtime

    def no_taichi(*a, **k):
        raise AssertionError("Taichi was started before the memory check")
    monkeypatch.setattr(lattice, "physical_memory", lambda: 8 * 2**30)
    monkeypatch.setattr(runtime, "init", no_taichi)
    fails(["bench", "--threads", "1", "--L", "8", "--steps", "5", "--batch", "100000000"], capsys,
          "parameter 'batch' = 100000000", "too large for this machine", "8 GiB", "allowed here: at most")
    fails(["bench", "--threads", "1", "--L", "1000000", "--steps", "5"], capsys,
          "parameter 'L' = 1000000", "too large for this machine", "3 <= L <= ")


def test_bench_json_empty_is_refused(capsys):
    fails(["bench", "--L", "8", "--steps", "5", "--json", ""], capsys, "option '--json' = ''", "is empty")


# ------------------------------------------------------------------ misleading messages (#10)
def test_a_parent_that_is_a_file_is_named(tmp_path, capsys):
    blocker = tmp_path / "f"
    blocker.write_text("x")
    for out in (blocker / "r.h5", blocker / "g" / "r.h5"):
        err = fails(["run", "--L", "6", "--until", "0.005", "-q", "--out", out], capsys,
                    f"run file {str(out)!r} cannot be written", f"{str(blocker)!r} is a file, not a folder")
        assert "File exists" not in err and "Not a directory" not in err
    fails(["demo", "--L", "6", "--until", "0.005", "-q", "--out-dir", blocker], capsys,
          f"option '--out-dir' = {str(blocker)!r} is a file, not a folder")
    fails(["demo", "--L", "6", "--until", "0.005", "-q", "--out-dir", blocker / "x"], capsys,
          f"'--out-dir' = {str(blocker / 'x')!r} cannot be made", f"{str(blocker)!r} is a file, not a folder")
    fails(["bench", "--L", "8", "--steps", "5", "--json", blocker / "b.json"], capsys,
          "JSON file", f"{str(blocker)!r} is a file, not a folder")
    assert [p.name for p in tmp_path.iterdir()] == ["f"] and blocker.read_text() == "x"


def test_atomic_write_names_a_parent_that_is_a_file(tmp_path):
    from taichi_shrink.atomic import atomic_write, why_not_a_folder
    from taichi_shrink.errors import OutputPathError
    blocker = tmp_path / "f"
    blocker.write_text("x")
    with pytest.raises(OutputPathError, match=r"'.*/f' is a file, not a folder"):
        with atomic_write(blocker / "x.json"):
            pass
    assert why_not_a_folder(blocker / "a" / "b") == f"{str(blocker)!r} is a file, not a folder"
    assert why_not_a_folder(tmp_path / "a" / "b") is None and why_not_a_folder(tmp_path) is None


def test_a_directory_given_as_a_run_file_is_named(tmp_path, capsys):
    d = tmp_path / "dir.h5"
    d.mkdir()
    fails(["analyze", "-q", d, "--out", tmp_path / "s.csv"], capsys,
          f"run file {str(d)!r} is a directory, not a run file")
    fails(["render", d, "--at", "0.001", "--out", tmp_path / "f.png"], capsys,
          f"run file {str(d)!r} is a directory")
    fails(["render", "-q", d, "--out", tmp_path / "m.mp4"], capsys, "is a directory")
    fails(["analyze", "-q", tmp_path / "nope.h5", "--out", tmp_path / "s.csv"], capsys, "does not exist")
    assert [p.name for p in tmp_path.iterdir()] == ["dir.h5"]


def test_an_empty_path_is_reported_as_empty(run_path, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for argv, words in (
            (["run", "--L", "6", "--until", "0.005", "-q", "--out", ""], ["option '--out' = '' is empty", "RUN.h5"]),
            (["analyze", "-q", run_path, "--out", ""], ["option '--out' = '' is empty", ".csv"]),
            (["analyze", "-q", "", "--out", "s.csv"], ["run file name '' is empty"]),
            (["render", run_path, "--at", "0.001", "--out", ""], ["parameter 'out' = '' is empty", "F.png"]),
            (["render", "", "--at", "0.001", "--out", "f.png"], ["run file name '' is empty"])):
        err = fails(argv, capsys, *words)
        assert "'.'" not in err
    cfg = tmp_path / "c.toml"
    cfg.write_text('L = 6\nuntil = 0.005\nout = ""\n')
    fails(["run", "--config", cfg, "-q"], capsys, "option '--out' = '' is empty")
    assert [p.name for p in tmp_path.iterdir()] == ["c.toml"]


def test_a_dataset_of_the_wrong_shape_is_named_with_its_file(run_path, tmp_path, capsys):
    bad = copy_run(run_path, tmp_path / "wrong_shape.h5")
    with h5py.File(bad, "a") as f:
        n = f["beams/i"].shape[0]
        del f["beams/broken_at"]
        f["beams/broken_at"] = np.full(5, np.nan)
    for argv in (["render", bad, "--at", "0.001", "--out", tmp_path / "f.png"],
                 ["render", "-q", bad, "--out", tmp_path / "m.mp4"],
                 ["analyze", "-q", bad, "--out", tmp_path / "s.csv"]):
        fails(argv, capsys, f"run file {str(bad)!r}", "dataset beams/broken_at", "shape (5,)",
              f"expected ({n},)", "one per beam")
    bad2 = copy_run(run_path, tmp_path / "verts.h5")
    with h5py.File(bad2, "a") as f:
        del f["lattice/seeds"]
        f["lattice/seeds"] = np.zeros((3, 3))
    fails(["render", bad2, "--at", "0.001", "--out", tmp_path / "f.png"], capsys,
          "verts.h5", "dataset lattice/seeds of shape (3, 3)", "one per polygon, as lattice/area")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["verts.h5", "wrong_shape.h5"]


# ------------------------------------------------------------------ nonsense accepted (#11)
@pytest.mark.parametrize("version", [999, 2, 0, "x"])
def test_a_run_file_of_another_format_version_is_refused(run_path, tmp_path, capsys, version):
    bad = copy_run(run_path, tmp_path / "future.h5")
    with h5py.File(bad, "a") as f:
        f.attrs["format_version"] = version
    newer = ["made by a newer taichi-shrink", "upgrade"] if version in (999, 2) else []
    for argv in (["analyze", "-q", bad, "--out", tmp_path / "s.csv"],
                 ["render", bad, "--at", "0.001", "--out", tmp_path / "f.png"],
                 ["render", "-q", bad, "--out", tmp_path / "m.mp4"]):
        fails(argv, capsys, f"run file {str(bad)!r}", f"format version {version!r}", "reads format version 1",
              *newer)
    assert [p.name for p in tmp_path.iterdir()] == ["future.h5"]


def test_a_run_file_without_a_format_version_is_still_read(run_path, tmp_path, capsys):
    old = copy_run(run_path, tmp_path / "old.h5")
    with h5py.File(old, "a") as f:
        del f.attrs["format_version"]
    assert main(["analyze", "-q", str(old), "--grid", "3", "--out", str(tmp_path / "s.csv")]) == 0


@pytest.mark.parametrize("mode", ["fragments", "cracks", "lattice"])
def test_render_colorbar_without_a_strain_palette_is_refused(run_path, tmp_path, capsys, mode):
    out = tmp_path / "f.png"
    fails(["render", run_path, "--at", "0.001", "--mode", mode, "--colorbar", "--out", out], capsys,
          "option '--colorbar'", "mode 'strain'", f"mode {mode!r} has no palette")
    assert not out.exists()


def test_demo_out_dir_empty_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    fails(["demo", "--L", "6", "--until", "0.005", "-q", "--out-dir", ""], capsys,
          "option '--out-dir' = '' is empty", "./demo-output")
    cfg = tmp_path / "c.toml"
    cfg.write_text('L = 6\nuntil = 0.005\nout_dir = ""\n')
    fails(["demo", "--config", cfg, "-q"], capsys, "'--out-dir' = '' is empty")
    assert [p.name for p in tmp_path.iterdir()] == ["c.toml"]


# ------------------------------------------------------------------ files left behind (#12)
def test_demo_checks_the_options_before_making_its_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    fails(["demo", "--L", "6", "--until", "0.005", "-q", "--out-dir", "od", "--movie", "x.gif"], capsys,
          "movie file 'x.gif'", ".mp4 or .m4v")
    fails(["demo", "--L", "6", "--until", "0.005", "-q", "--out-dir", "od/a", "--mode", "heat"], capsys, "'mode'")
    fails(["demo", "--L", "6", "--until", "0.005", "-q", "--out-dir", "od", "--snapshot-at", "0.1"], capsys,
          "'--snapshot-at'")
    fails(["run", "--L", "6", "--until", "0.005", "-q", "--out", "new/r.h5", "--movie", "x.gif"], capsys,
          "movie file 'x.gif'")
    assert list(tmp_path.iterdir()) == []


def test_demo_removes_the_folders_it_made_when_a_path_check_fails(ti_f64, tmp_path, monkeypatch, capsys):
    """A movie that cannot be written is found only after demo's folder was made (with its
    run file's check): the empty folders it made are removed."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "kept").mkdir()
    fails(["demo", "--L", "6", "--until", "0.005", "-q", "--out-dir", "kept/od/a",
           "--movie", "/proc/x.mp4"], capsys, "movie file '/proc/x.mp4' cannot be written")
    assert [p.name for p in tmp_path.iterdir()] == ["kept"] and list((tmp_path / "kept").iterdir()) == []


@pytest.mark.parametrize("value, words", [("-1e-6", "= -1e-06 is out of range; allowed: 0 < dt"),
                                          ("-2E3", "= -2000.0 is out of range"),
                                          ("-inf", "= -inf must be finite")])
def test_a_negative_number_in_exponent_form_is_a_value(tmp_path, capsys, value, words):
    """--dt -1e-6 is the value -1e-6, refused by the range check, not an option that
    leaves --dt without its argument."""
    out = tmp_path / "r.h5"
    assert main(["run", "--dt", value, "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("taichi-shrink: error: parameter 'dt'") and words in err, err
    assert not out.exists()


def test_a_checkpoint_interval_that_writes_thousands_is_warned_about(tmp_path, caplog):
    """--checkpoint-every 1e-6 to until 0.002 would write ~2000 checkpoints: a warning
    that says how many and suggests an interval; the run still runs and its file is
    written."""
    import logging
    out = tmp_path / "r.h5"
    with caplog.at_level(logging.WARNING, logger="taichi_shrink"):
        assert main(["run", "--L", "6", "--until", "0.002", "--threads", "1", "--checkpoint-every", "1e-6",
                     "--out", str(out), "-q"]) == 0
    text = " ".join(r.getMessage() for r in caplog.records)
    assert "writes about 2000 checkpoints" in text and "--checkpoint-every 2e-05" in text, text
    assert out.exists()


def test_structural_disorder_given_with_a_seeds_file_is_warned_about(tmp_path, caplog):
    """--a with --seeds changes nothing (the lattice is the file's): a warning says so."""
    import logging

    import numpy as np
    seeds = tmp_path / "s.npy"
    g = (np.arange(6) + 0.5)
    np.save(seeds, np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) + 0.01 * np.sin(np.arange(72)).reshape(36, 2))
    out = tmp_path / "r.h5"
    with caplog.at_level(logging.WARNING, logger="taichi_shrink"):
        assert main(["run", "--L", "6", "--until", "0.001", "--threads", "1", "--seeds", str(seeds), "--a", "0.3",
                     "--out", str(out), "-q"]) == 0
    assert any("parameter 'a' = 0.3 has no effect with a seeds file" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="taichi_shrink"):
        assert main(["run", "--L", "6", "--until", "0.001", "--threads", "1", "--seeds", str(seeds),
                     "--out", str(out), "-q"]) == 0
    assert not any("has no effect" in r.getMessage() for r in caplog.records)


def test_analyze_refuses_a_run_file_given_twice(run_path, tmp_path, capsys, monkeypatch):
    """The same run file twice, under one name or under two (a link): its rows would count
    twice; and a strain given twice."""
    link = tmp_path / "again.h5"
    link.symlink_to(run_path)
    out = tmp_path / "s.csv"
    fails(["analyze", "-q", run_path, run_path, "--grid", "3", "--out", out], capsys,
          f"run file {str(run_path)!r} is given twice", "give each run file once")
    fails(["analyze", "-q", run_path, link, "--grid", "3", "--out", out], capsys,
          f"as {str(run_path)!r} and as {str(link)!r}")
    fails(["analyze", "-q", run_path, "--strains", "0.001,0.002,0.001", "--out", out], capsys,
          "parameter 'strains' = '0.001,0.002,0.001' gives a strain twice")
    assert not out.exists()


@pytest.mark.parametrize("dataset", ["lattice/verts", "lattice/area", "lattice/seeds"])
def test_a_run_file_with_non_finite_geometry_is_refused(run_path, tmp_path, capsys, dataset):
    """NaN where a run file never has one (vertices, areas, seeds) is a damaged file:
    analyze and render say so instead of drawing or counting it."""
    bad = copy_run(run_path, tmp_path / "bad.h5")
    with h5py.File(bad, "a") as f:
        values = f[dataset][()]
        values.flat[1] = np.nan
        f[dataset][...] = values
    for argv in (["analyze", "-q", bad, "--grid", "3", "--out", tmp_path / "s.csv"],
                 ["render", bad, "--at", "0.001", "--mode", "cracks", "--out", tmp_path / "f.png"]):
        fails(argv, capsys, f"run file {str(bad)!r} has non-finite values in dataset {dataset}", "damaged")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]
