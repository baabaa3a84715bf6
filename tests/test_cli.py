"""The documented commands, end to end on tiny layers, and their one-line errors."""

import json
import os
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from taichi_shrink.cli import main
from workers import THREADS


def test_run_end_to_end_with_config_and_override(ti_f64, tmp_path, capsys):
    cfg = tmp_path / "layer.toml"
    cfg.write_text("L = 6\ndelta = 0.2\nuntil = 0.03\nseed = 4\n")
    out = tmp_path / "r.h5"
    rc = main(["run", "--config", str(cfg), "--delta", "0.6", "--out", str(out), "-q"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "onset strain" in text and "broken fraction" in text and "beam-steps/s" in text
    with h5py.File(out) as f:
        params = json.loads(f.attrs["params"])
        assert params["delta"] == 0.6 and params["L"] == 6 and params["seed"] == 4
        assert np.isfinite(f["beams/broken_at"][()]).any()


@pytest.mark.parametrize("argv, words", [
    (["--delta", "1.5"], ["'delta'", "1.5", "0 <= delta <= 1"]),
    (["--L", "-3"], ["'L'", "-3"]),
    (["--L", "100000"], ["'L'", "100000", "too large for this machine", "3 <= L <= "]),
    (["--out", "RUN.csv"], ["'out'", "RUN.csv", ".h5, .hdf5"]),
    (["--E=-1e9"], ["'E'", "0 < E"]),
    (["--dt", "0"], ["'dt'"]),
    (["--seeds", "/no/such/seeds.npy"], ["seeds file", "/no/such/seeds.npy"]),
    (["--snapshot-at", "0.2", "--until", "0.05"], ["--snapshot-at", "0.2", "until"]),
    # picture options are checked also where no picture is asked for
    (["--mode", "foo"], ["'mode'", "foo", "strain, cracks, fragments, lattice"]),
    (["--fps", "0"], ["'fps'", "0 < fps"]),
    (["--width", "333"], ["'width'", "333", "even"]),
    (["--frame-every", "-1"], ["'frame_every'", "0 < frame_every"]),
    (["--checkpoint-every", "0"], ["'--checkpoint-every'", "= 0.0", "0 < checkpoint_every < until = 0.05"]),
    (["--checkpoint-every", "nan"], ["'--checkpoint-every'", "nan", "0 < checkpoint_every"]),
    (["--checkpoint-every", "0.05"], ["'--checkpoint-every'", "0.05", "< until = 0.05"]),
])
def test_bad_input_one_line_exit_2(ti_f64, tmp_path, capsys, argv, words):
    argv = [str(tmp_path / a) if a == "RUN.csv" else a for a in argv]
    out = [] if "--out" in argv else ["--out", str(tmp_path / "r.h5")]
    rc = main(["run", "--L", "6", *argv, *out, "-q"] if "--L" not in argv else ["run", *argv, *out, "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err
    assert not (tmp_path / "r.h5").exists() and not (tmp_path / "RUN.csv").exists()


def test_a_config_file_sets_the_output_options_too(ti_f64, tmp_path, capsys):
    """The options of run besides the model parameters (movie, fps, mode, snapshot_at,
    snapshot_dir, out, ...) may be keys of the config file; the command line overrides them."""
    import imageio.v3 as iio
    cfg = tmp_path / "job.toml"
    cfg.write_text(f"L = 6\nuntil = 0.004\nmovie = '{tmp_path / 'a.mp4'}'\nfps = 15\nmode = 'cracks'\n"
                   f"snapshot-at = [0.002, 0.004]\nsnapshot_dir = '{tmp_path / 'stills'}'\n"
                   f"out = '{tmp_path / 'a.h5'}'\n")
    assert main(["run", "--config", str(cfg), "-q"]) == 0
    assert (tmp_path / "a.h5").is_file()
    assert sorted(p.name for p in (tmp_path / "stills").iterdir()) == ["cracks_eps0.002000.png",
                                                                      "cracks_eps0.004000.png"]
    assert iio.immeta(tmp_path / "a.mp4", plugin="FFMPEG")["fps"] == pytest.approx(15)
    assert main(["run", "--config", str(cfg), "--fps", "20", "--movie", str(tmp_path / "b.mp4"),
                 "--out", str(tmp_path / "b.h5"), "-q"]) == 0
    assert (tmp_path / "b.h5").is_file()
    assert iio.immeta(tmp_path / "b.mp4", plugin="FFMPEG")["fps"] == pytest.approx(20)
    capsys.readouterr()
    for line, words in (("fps = 'fast'", ["'fps' = 'fast'", "a number"]),
                        ("snapshot_at = ['x']", ["'snapshot_at'", "list of strains"]),
                        ("width = 64.5", ["'width' = 64.5", "an integer"]),
                        ("stiffness = 2", ["'stiffness'", "for this command: movie, fps"])):
        bad = tmp_path / "bad.toml"
        bad.write_text(f"L = 6\n{line}\n")
        assert main(["run", "--config", str(bad), "--out", str(tmp_path / "c.h5")]) == 2
        err = capsys.readouterr().err
        assert all(w in err for w in words) and len(err.strip().splitlines()) == 1, err
    assert main(["run", "--L", "6"]) == 2
    assert "option '--out' is missing" in capsys.readouterr().err
    assert not (tmp_path / "c.h5").exists()


def test_unknown_config_key_and_unwritable_output(ti_f64, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("L = 6\nstiffness = 2\n")
    assert main(["run", "--config", str(cfg), "--out", str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err
    assert "'stiffness'" in err and "known parameters" in err
    assert main(["run", "--L", "6", "--out", "/proc/no/r.h5"]) == 2
    assert "/proc/no/r.h5" in capsys.readouterr().err
    # a folder that exists and passes os.access (for root) but refuses new files
    assert main(["run", "--L", "6", "--out", "/proc/r.h5"]) == 2
    err = capsys.readouterr().err
    assert "/proc/r.h5" in err and "cannot be written" in err and len(err.strip().splitlines()) == 1, err
    unreadable = tmp_path / "seeds.csv"
    unreadable.write_text("x,y\nfoo,bar\n")
    assert main(["run", "--L", "6", "--seeds", str(unreadable), "--out", str(tmp_path / "r.h5")]) == 2
    assert "seeds file" in capsys.readouterr().err


def test_bench_writes_its_throughput_and_the_numpy_ratio(ti_f64, tmp_path, capsys):
    """`taichi-shrink bench`: the keys the JSON file must have, consistent with each other
    and with the layer timed, breaking active, the numpy reference's ratio; bad input is
    refused with the option named."""
    from taichi_shrink import Params, build_lattice
    out = tmp_path / "b.json"
    assert main(["bench", "--L", "12", "--steps", "60", "--warmup", "200", "--threads", str(THREADS),
                 "--baseline", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert {"beam_steps_per_s", "steps_per_s", "L", "batch", "threads", "precision"} <= res.keys()
    assert (res["L"], res["batch"], res["threads"], res["precision"], res["steps"]) == (12, 1, THREADS, "f64", 60)
    assert (res["polygons"], res["beams"]) == (144, build_lattice(Params(L=12, seed=0)).n_beams)
    assert res["steps_per_s"] == pytest.approx(60 / res["wall_s"])
    assert res["beam_steps_per_s"] == pytest.approx(res["steps_per_s"] * res["beams"])
    assert 0 < res["broken_beams"] < res["beams"]                 # breaking active
    assert res["ratio_vs_numpy"] == pytest.approx(res["beam_steps_per_s"] / res["numpy_beam_steps_per_s"])
    assert res["ratio_vs_numpy_bonds"] == pytest.approx(res["beam_steps_per_s"] / res["numpy_bonds_beam_steps_per_s"])
    assert res["numpy_bonds_steps_per_s"] * res["beams"] == pytest.approx(res["numpy_bonds_beam_steps_per_s"])
    assert 0 < res["cores_used"] <= THREADS + 0.5
    assert res["cpu"] and res["cores"] >= 1 and all(c["size_kib"] > 0 for c in res["caches"])
    # the threads' round trip (engine/latency.py), where a team of two or more steps
    assert (res["round_trip_ns"] is None) == (THREADS == 1) and (THREADS == 1 or res["round_trip_ns"] > 0)
    printed = capsys.readouterr().out
    assert "M beam-steps/s" in printed and "cores used" in printed and "ratio" in printed
    assert "lean numpy bond step" in printed
    assert f"on {res['cpu']}, {res['cores']} core" in printed
    assert main(["bench", "--L", "2"]) == 2
    assert "'--L' = 2" in capsys.readouterr().err
    for argv, words in ((["--warmup", "-1"], "'--warmup' = -1"), (["--strain-ratio", "3"], "'--strain-ratio' = 3"),
                        (["--json", "/proc/b.json"], "/proc/b.json"), (["--json", str(tmp_path)], "directory")):
        assert main(["bench", "--L", "12", "--steps", "60", "--warmup", "20", *argv]) == 2
        out, err = capsys.readouterr()
        assert words in err and len(err.strip().splitlines()) == 1, err
        assert out == ""                                   # refused before anything was timed


def test_console_script_and_argparse_errors():
    exe = shutil.which("taichi-shrink")
    assert exe, "console script not installed"
    r = subprocess.run([exe, "run", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--delta" in r.stdout and "--strain-rate" in r.stdout
    r = subprocess.run([exe, "run", "--L", "abc", "--out", "x.h5"], capture_output=True, text=True)
    assert r.returncode == 2 and "--L" in r.stderr


def test_python_dash_m_runs_the_command_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "taichi_shrink", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("taichi-shrink ")
    r = subprocess.run([sys.executable, "-m", "taichi_shrink", "run", "--delta", "1.5", "--out", str(tmp_path / "x.h5")],
                       capture_output=True, text=True)
    assert r.returncode != 0 and "'delta' = 1.5" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.h5").exists()


def test_demo_writes_run_file_movie_stills_and_summary(ti_f64, tmp_path, capsys):
    out = tmp_path / "demo-output"
    rc = main(["demo", "--L", "8", "--until", "0.03", "--out-dir", str(out), "-q"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "onset strain" in text and "broken fraction" in text and "steps/s" in text
    assert (out / "demo.h5").is_file()
    import imageio
    reader = imageio.get_reader(out / "demo.mp4")
    n = sum(1 for _ in reader)
    assert n >= 100
    stills = sorted(out.glob("*.png"))
    assert len(stills) == 5
    with h5py.File(out / "demo.h5") as f:
        assert f["snapshots/strain"].shape == (5,)


def test_render_and_analyze_from_the_run_file(ti_f64, tmp_path, capsys):
    run = tmp_path / "r.h5"
    assert main(["run", "--L", "8", "--until", "0.03", "--delta", "0.4", "--snapshot-at", "0.025",
                 "--out", str(run), "-q"]) == 0
    for mode in ("fragments", "cracks", "lattice", "strain"):
        png = tmp_path / f"{mode}.png"
        assert main(["render", str(run), "--at", "0.025", "--mode", mode, "--out", str(png)]) == 0
        assert png.stat().st_size > 1000
    csv = tmp_path / "stats.csv"
    assert main(["analyze", str(run), "--strains", "0.02,0.025,0.03", "--out", str(csv)]) == 0
    lines = csv.read_text().splitlines()
    assert len(lines) == 4 and lines[0].startswith("strain,broken_fraction,")


def test_cuda_switch_runs_or_says_it_is_unavailable(tmp_path):
    exe = shutil.which("taichi-shrink")
    r = subprocess.run([exe, "run", "--L", "6", "--until", "0.01", "--arch", "cuda", "--out",
                        str(tmp_path / "c.h5"), "-q"], capture_output=True, text=True)
    if r.returncode == 0:   # a machine with a GPU: the same run on the CUDA backend
        assert (tmp_path / "c.h5").is_file()
    else:
        assert r.returncode == 2 and "'arch' = 'cuda' is not available" in r.stderr
        assert not (tmp_path / "c.h5").exists()


def test_no_taichi_banner_on_stdout(tmp_path):
    exe = shutil.which("taichi-shrink")
    r = subprocess.run([exe, "run", "--L", "6", "--until", "0.01", "--out", str(tmp_path / "r.h5"), "-q"],
                       capture_output=True, text=True, check=True)
    assert r.stdout.splitlines()[0].startswith("run file")


def test_log_lines_and_progress_go_to_stderr(tmp_path):
    """stdout holds only the summary, whatever is logged or drawn as progress beside it
    (a warning, here the movie's line, must not land in a piped summary)."""
    exe = shutil.which("taichi-shrink")
    r = subprocess.run([exe, "run", "--L", "6", "--until", "0.002", "--movie", str(tmp_path / "m.mp4"),
                        "--out", str(tmp_path / "r.h5")], capture_output=True, text=True, check=True)
    assert r.stdout.splitlines()[0].startswith("run file") and "wrote movie" not in r.stdout
    assert "wrote movie" in r.stderr and "strain" in r.stderr


@pytest.mark.skipif(shutil.which("taskset") is None or len(os.sched_getaffinity(0)) < 2,
                    reason="needs taskset and two cores")
def test_default_threads_are_the_cores_the_process_may_run_on(tmp_path):
    """threads = 0 means the cores of the process's CPU affinity (taskset, a batch
    system's cpuset), not all of the machine's: spinning team threads that outnumber the
    cores slow each other down."""
    exe = shutil.which("taichi-shrink")
    results = {}
    for cpus in ("0", "0,1"):
        out = tmp_path / f"b{cpus}.json"
        subprocess.run(["taskset", "-c", cpus, exe, "bench", "--L", "8", "--steps", "50", "--warmup", "10",
                        "--json", str(out)], check=True, capture_output=True)
        results[cpus] = json.loads(out.read_text())
    assert (results["0"]["threads"], results["0"]["team"]) == (1, 1)
    assert (results["0,1"]["threads"], results["0,1"]["team"]) == (2, 2)


def test_a_failed_atomic_write_names_the_file_and_leaves_nothing(tmp_path):
    """An OSError while the file is written or moved into place comes out as an
    OutputPathError naming the target; the temporary file is gone, the target untouched."""
    from taichi_shrink.atomic import atomic_write
    from taichi_shrink.errors import OutputPathError
    target = tmp_path / "out.csv"
    target.mkdir()
    (target / "keep").write_text("x")            # os.replace onto a non-empty folder fails
    with pytest.raises(OutputPathError, match="out.csv"):
        with atomic_write(target) as tmp:
            with open(tmp, "w") as fh:
                fh.write("a,b\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]
    assert (target / "keep").read_text() == "x"
    with pytest.raises(ValueError, match="not an OSError"):    # other errors pass unchanged
        with atomic_write(tmp_path / "other.csv"):
            raise ValueError("not an OSError")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_machine_line_names_the_cpu_and_its_caches():
    """The line `bench` prints under its rate: the CPU, its cores, the data and unified
    caches (instruction caches left out), sizes in KiB or whole MiB."""
    from taichi_shrink.bench import describe_machine
    info = {"cpu": "AMD EPYC", "cores": 2, "caches": [
        {"level": 1, "type": "Data", "size_kib": 32, "ways": 8, "shared_cpus": "0"},
        {"level": 1, "type": "Instruction", "size_kib": 32, "ways": 8, "shared_cpus": "0"},
        {"level": 2, "type": "Unified", "size_kib": 2048, "ways": 16, "shared_cpus": "0"},
        {"level": 3, "type": "Unified", "size_kib": 1536, "ways": 12, "shared_cpus": "0-1"}]}
    assert describe_machine(info) == "AMD EPYC, 2 cores; L1d 32 KiB, L2 2 MiB, L3 1536 KiB"
    assert describe_machine({"cpu": "x86_64", "cores": 1, "caches": []}) == "x86_64, 1 core"


@pytest.mark.parametrize("argv, says", [
    (["sweep", "--out", "{tmp}/s"], "the finished runs are kept; repeat the command to resume"),
    (["run", "--out", "{tmp}/a.h5"], "no run file was written for the unfinished run"),
    (["render", "{tmp}/a.h5", "--at", "0.01", "--out", "{tmp}/a.png"], "no picture or movie was written"),
])
@pytest.mark.parametrize("stop, status, how", [(KeyboardInterrupt, 130, "interrupted"),
                                               ("Terminated", 143, "terminated")])
def test_an_interrupted_command_says_what_it_leaves(monkeypatch, tmp_path, capsys, argv, says, stop, status, how):
    """Ctrl-C in a command: exit status 130 and one line on stderr that says what the
    command leaves behind (a sweep: its finished runs, and how to resume), no traceback;
    SIGTERM (Terminated, which the command line raises for it) the same, with 143."""
    import taichi_shrink.cli as cli
    from taichi_shrink.errors import Terminated
    stop = Terminated if stop == "Terminated" else stop

    real = cli.build_parser

    def parser():
        p = real()

        def interrupted(args):
            raise stop

        for action in p._subparsers._group_actions:
            action.choices[argv[0]].set_defaults(func=interrupted)
        return p

    monkeypatch.setattr(cli, "build_parser", parser)
    assert cli.main([a.format(tmp=tmp_path) for a in argv]) == status
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1] == f"taichi-shrink: {how}; {cli._INTERRUPTED[argv[0]]}"
    assert says in err and "Traceback" not in err


def test_picture_options_without_pictures_are_warned_about(ti_f64, tmp_path, caplog):
    """A picture option given without what it needs to change anything (--fps without
    --movie, --mode without --movie or --snapshot-at) runs, with a warning naming the
    option, its value and what it needs; with --snapshot-at, --mode draws the stills and
    only --fps is warned about."""
    out = str(tmp_path / "r.h5")
    with caplog.at_level("WARNING", logger="taichi_shrink"):
        assert main(["run", "--L", "6", "--until", "0.002", "--fps", "10", "--mode", "cracks", "--out", out,
                     "-q"]) == 0
    said = [r.getMessage() for r in caplog.records]
    assert "option '--fps' = 10.0 changes nothing without --movie" in said, said
    assert "option '--mode' = cracks changes nothing without --movie or --snapshot-at" in said, said
    caplog.clear()
    with caplog.at_level("WARNING", logger="taichi_shrink"):
        assert main(["run", "--L", "6", "--until", "0.002", "--fps", "10", "--mode", "cracks", "--snapshot-at",
                     "0.001", "--snapshot-dir", str(tmp_path), "--out", out, "-q"]) == 0
    said = [r.getMessage() for r in caplog.records]
    assert "option '--fps' = 10.0 changes nothing without --movie" in said, said
    assert not any("'--mode'" in m for m in said), said
    assert (tmp_path / "cracks_eps0.001000.png").exists()
