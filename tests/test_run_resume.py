"""``taichi-shrink run --checkpoint-every``: a run interrupted half-way (Ctrl-C, SIGTERM)
and run again resumes from its checkpoint and writes the run file and stills of the
uninterrupted run; what cannot go on (a movie, an observer that wants a strain already
passed) stops with a message that says so."""

from __future__ import annotations

import imageio.v2 as iio2
import numpy as np
import pytest

import taichi_shrink as ts
from taichi_shrink.cli import checkpoint_path, main
from taichi_shrink.runfile import read_run
from taichi_shrink.simulation import Simulation, simulate

from observers import Interrupt, WantsOnce
from processes import terminate_when
from workers import THREADS

LAYER = "L = 8\ndelta = 0.5\nseed = 11\nuntil = 0.03\nstrain-rate = 1.0\n"


def _argv(tmp_path, name, *extra):
    return ["run", "--config", str(tmp_path / "layer.toml"), "--snapshot-at", "0.005,0.025",
            "--snapshot-dir", str(tmp_path / name), "--out", str(tmp_path / f"{name}.h5"), *extra, "-q"]


def test_an_interrupted_run_resumes_from_its_checkpoint(ti_f64, tmp_path, monkeypatch, capsys, caplog):
    (tmp_path / "layer.toml").write_text(LAYER + "checkpoint-every = 0.004\n")   # a config key too
    assert main(_argv(tmp_path, "whole")) == 0
    whole = read_run(tmp_path / "whole.h5")
    assert np.isfinite(whole.broken_at).any() and "resumed_at" not in whole.attrs

    # Ctrl-C right after the second checkpoint (strain 0.008)
    real = Simulation._save_checkpoint
    saved = []

    def save_then_stop(self, path):
        real(self, path)
        saved.append(self.strain)
        if len(saved) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(Simulation, "_save_checkpoint", save_then_stop)
    out = tmp_path / "part.h5"
    ckpt = checkpoint_path(out)
    capsys.readouterr()
    assert main(_argv(tmp_path, "part")) == 130
    err = capsys.readouterr().err
    assert f"its state at the last checkpoint is kept in {ckpt}: repeat the command to resume" in err
    assert not out.exists() and ckpt.exists() and Simulation.checkpoint_strain(ckpt) == saved[-1]
    first_still = tmp_path / "part" / "strain_eps0.005000.png"
    assert first_still.exists()
    first_still.unlink()           # drawn again on resume, from the state the checkpoint kept
    monkeypatch.setattr(Simulation, "_save_checkpoint", real)

    # a movie cannot go on from a checkpoint: stopped before the run, the checkpoint kept
    assert main(_argv(tmp_path, "part", "--movie", str(tmp_path / "m.mp4"))) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'--movie'" in err and str(ckpt) in err, err
    assert ckpt.exists() and not (tmp_path / "m.mp4").exists()

    # the same command again: resumed, the uninterrupted run's results bit for bit
    with caplog.at_level("INFO", logger="taichi_shrink"):
        assert main(_argv(tmp_path, "part")) == 0
    assert "resuming from" in caplog.text
    text = capsys.readouterr().out
    assert "resumed         at step" in text, text
    assert not ckpt.exists()
    part = read_run(out)
    np.testing.assert_array_equal(part.attrs["resumed_at"], [saved[-1]])
    np.testing.assert_array_equal(part.broken_at, whole.broken_at)
    np.testing.assert_array_equal(part.beams["broken_step"], whole.beams["broken_step"])
    for k in whole.history:
        np.testing.assert_array_equal(part.history[k], whole.history[k], err_msg=k)
    for k in whole.snapshots:
        np.testing.assert_array_equal(part.snapshots[k], whole.snapshots[k], err_msg=k)
    assert part.attrs["steps"] == whole.attrs["steps"]
    for name in ("strain_eps0.005000.png", "strain_eps0.025000.png"):
        assert (tmp_path / "part" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


def test_checkpoint_left_behind_unreadable_or_of_other_parameters(ti_f64, tmp_path, capsys, caplog):
    (tmp_path / "layer.toml").write_text(LAYER.replace("until = 0.03", "until = 0.002"))
    out = tmp_path / "r.h5"
    ckpt = checkpoint_path(out)
    ckpt.write_bytes(b"not a checkpoint")
    # without --checkpoint-every the run starts afresh, warns, and leaves the file
    with caplog.at_level("WARNING", logger="taichi_shrink"):
        assert main(["run", "--config", str(tmp_path / "layer.toml"), "--out", str(out), "-q"]) == 0
    assert f"is kept in {ckpt}; give --checkpoint-every to resume from it" in caplog.text
    assert ckpt.exists()
    out.unlink()
    capsys.readouterr()
    # with it, a file that is no checkpoint stops the run before it starts
    assert main(["run", "--config", str(tmp_path / "layer.toml"), "--checkpoint-every", "0.001", "--out",
                 str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"checkpoint {str(ckpt)!r} cannot be read" in err, err
    assert "remove it to start the run afresh" in err and not out.exists()
    # and so does the checkpoint of another run
    p = ts.Params(L=8, until=0.002, seed=3, strain_rate=1.0)
    with pytest.raises(KeyboardInterrupt):
        simulate(p, checkpoint=ckpt, checkpoint_every=0.0005, observers=[Interrupt(0.0012)])
    assert main(["run", "--config", str(tmp_path / "layer.toml"), "--checkpoint-every", "0.001", "--out",
                 str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert "belongs to other parameters; remove it to start the run afresh" in err, err
    assert ckpt.exists() and not out.exists()


def test_what_cannot_go_on_from_a_checkpoint_says_so(ti_f64, tmp_path):
    from taichi_shrink.viz.movie import LiveOutput
    p = ts.Params(L=8, until=0.004, seed=3, strain_rate=1.0)
    ckpt = tmp_path / "r.ckpt.npz"
    with pytest.raises(KeyboardInterrupt):
        simulate(p, checkpoint=ckpt, checkpoint_every=0.001, observers=[Interrupt(0.0025)])
    at = Simulation.checkpoint_strain(ckpt)
    assert 0.002 <= at < 0.0025
    # an observer that wants a strain the run has passed
    with pytest.raises(ts.ParameterError, match="has passed"):
        simulate(p, checkpoint=ckpt, resume=True, observers=[WantsOnce(0.001)])
    # a movie
    sim = Simulation(p)
    live = LiveOutput(sim.lattices[0], sim.specs[0].eps_th, movie=tmp_path / "m.mp4", until=p.until)
    with pytest.raises(ts.ParameterError, match="cannot go on in a run resumed from its checkpoint"):
        sim.run(checkpoint=ckpt, resume=True, observers=[live])
    assert not (tmp_path / "m.mp4").exists()
    # one that wants only later strains goes on, and the run ends as the uninterrupted one
    later = WantsOnce(0.003)
    res = simulate(p, checkpoint=ckpt, resume=True, observers=[later])
    assert later.at == float("inf") and not ckpt.exists()
    np.testing.assert_array_equal(res.broken_at, simulate(p).broken_at)


def test_sigterm_ends_a_run_as_ctrl_c_does(ti_f64, tmp_path, capsys):
    """SIGTERM, as a batch system sends at its time limit: exit status 143 and one line that
    says so and what is left; the movie closed with its frames so far, the checkpoint kept,
    no temporary file; the same command without the movie then resumes."""
    out, movie = tmp_path / "r.h5", tmp_path / "m.mp4"
    ckpt = checkpoint_path(out)
    argv = ["run", "--L", "20", "--delta", "0.5", "--seed", "11", "--until", "0.05",
            "--checkpoint-every", "0.002", "--out", str(out), "-q"]
    status, err = terminate_when([*argv, "--threads", "1", "--movie", movie], ckpt.exists, "a checkpoint")
    assert status == 143, err
    last = err.strip().splitlines()[-1]
    assert last == (f"taichi-shrink: terminated; no run file was written for the unfinished run; its state at "
                    f"the last checkpoint is kept in {ckpt}: repeat the command to resume from it"), err
    assert "Traceback" not in err and not out.exists() and ckpt.exists()
    reader = iio2.get_reader(movie, format="FFMPEG")
    try:
        assert sum(1 for _ in reader) >= 1
    finally:
        reader.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([ckpt.name, movie.name])
    at = Simulation.checkpoint_strain(ckpt)
    assert 0.002 <= at < 0.05
    assert main([*argv, "--threads", str(THREADS)]) == 0      # the threads do not change the result
    assert "resumed         at step" in capsys.readouterr().out
    np.testing.assert_array_equal(read_run(out).attrs["resumed_at"], [at])
    assert not ckpt.exists()


def test_a_checkpoint_holds_no_pickle_and_restores_the_stored_snapshots(ti_f64, tmp_path):
    """A checkpoint is arrays and JSON only (read with allow_pickle=False, nothing of the
    file's run as code); the snapshots stored before it come back bit for bit; a file of
    the earlier layout, whose metadata was pickled, is refused unread."""
    import json
    import pickle

    from taichi_shrink.simulation import CHECKPOINT_FORMAT
    p = ts.Params(L=8, until=0.004, seed=3, strain_rate=1.0)
    ckpt = tmp_path / "c.npz"
    with pytest.raises(KeyboardInterrupt):
        simulate(p, checkpoint=ckpt, checkpoint_every=0.001, snapshot_at=[0.0015, 0.003],
                 observers=[Interrupt(0.0025)])
    with np.load(ckpt, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
        meta = json.loads(z["meta_json"].tobytes().decode())
    assert meta["format"] == CHECKPOINT_FORMAT and len(meta["snap_rows"]) == 1 and meta["snaps"] == [0.003]
    res = simulate(p, checkpoint=ckpt, resume=True, snapshot_at=[0.0015, 0.003])
    ref = simulate(p, snapshot_at=[0.0015, 0.003])
    assert sorted(res.data.snapshots) == sorted(ref.data.snapshots) and len(ref.data.snapshots["strain"]) == 2
    for k in ref.data.snapshots:
        np.testing.assert_array_equal(res.data.snapshots[k], ref.data.snapshots[k], err_msg=k)
    for k in ref.data.history:
        np.testing.assert_array_equal(res.data.history[k], ref.data.history[k], err_msg=k)
    old = tmp_path / "old.npz"
    np.savez(old, meta=np.frombuffer(pickle.dumps({"strain": 0.1}), dtype=np.uint8))
    with pytest.raises(ts.InputFileError, match="an earlier version's checkpoint"):
        Simulation.checkpoint_strain(old)
