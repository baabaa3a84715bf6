"""Movies and stills: the MP4 decodes with the expected frames, PNGs are reproducible, and
bad output settings fail before the simulation starts."""

import math
import os
from pathlib import Path
from types import SimpleNamespace

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
import pytest

import taichi_shrink.runtime as runtime
from taichi_shrink.errors import OutputPathError, ParameterError
from taichi_shrink.lattice import build_lattice
from taichi_shrink.params import Params
from taichi_shrink.viz.movie import LiveOutput, MovieWriter, snapshot_name, write_png
from taichi_shrink.viz.yuv import rgb_to_yuv420p, rgb_to_yuv420p_numpy, yuv420p_size
from observers import Interrupt
from workers import THREADS


@pytest.fixture(scope="module")
def ti_cpu():
    return runtime.init(arch="cpu", threads=THREADS, precision="f64")


@pytest.fixture(scope="module")
def lattice():
    return build_lattice(Params(L=6, a=0.8, seed=2))


def frames(n, h=48, w=64):
    out = []
    for k in range(n):
        f = np.zeros((h, w, 3), dtype=np.uint8)
        f[:, : (k + 1) * w // n] = (200, 40, 40)
        out.append(f)
    return out


def decode(path):
    reader = iio2.get_reader(path, format="FFMPEG")
    meta = reader.get_meta_data()
    got = [np.asarray(f) for f in reader]
    reader.close()
    return meta, got


def test_movie_decodes_with_all_frames(tmp_path):
    path = tmp_path / "sub" / "m.mp4"
    with MovieWriter(path, fps=12) as mw:
        for f in frames(7):
            mw.append(f)
    assert path.is_file() and not list(path.parent.glob(".*tmp*"))
    meta, got = decode(path)
    assert len(got) == 7 and {g.shape for g in got} == {(48, 64, 3)}
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["fps"] == pytest.approx(12)
    # lossy, but the content is there: frame k is red up to column (k+1) w / 7
    assert got[0][:, :5, 0].mean() > 150 and got[0][:, -5:, 0].mean() < 60
    assert got[6][:, -5:, 0].mean() > 150


def test_movie_refuses_bad_frames_and_paths(tmp_path):
    mw = MovieWriter(tmp_path / "a.mp4")
    mw.append(frames(1)[0])
    with pytest.raises(ParameterError, match="64 x 48"):
        mw.append(np.zeros((50, 64, 3), dtype=np.uint8))
    with pytest.raises(ParameterError, match="uint8"):
        mw.append(np.zeros((48, 64, 3), dtype=np.float32))
    mw.close()
    odd = MovieWriter(tmp_path / "b.mp4")
    with pytest.raises(ParameterError, match="even"):
        odd.append(np.zeros((47, 64, 3), dtype=np.uint8))
    with pytest.raises(ParameterError, match="mp4"):
        MovieWriter(tmp_path / "c.gif")
    with pytest.raises(ParameterError, match="'fps'"):
        MovieWriter(tmp_path / "d.mp4", fps=0)
    with pytest.raises(ParameterError, match="'fps' = 1000 is out of range; allowed: 0 < fps <= 240"):
        MovieWriter(tmp_path / "d.mp4", fps=1000)
    slow = MovieWriter(tmp_path / "e.mp4", fps=12.5)           # a fractional rate is kept
    for k in range(3):
        slow.append(np.full((48, 64, 3), 40 * k, dtype=np.uint8))
    slow.close()
    assert iio.immeta(tmp_path / "e.mp4", plugin="FFMPEG")["fps"] == pytest.approx(12.5)
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    with pytest.raises(OutputPathError, match="movie file"):
        MovieWriter(blocker / "e.mp4")


def test_frames_are_handed_over_in_the_background_and_an_encoder_failure_is_raised(tmp_path):
    """append() queues the frame for the feeding thread and returns; the frames arrive in
    order (a frame changed by the caller after append is not affected); an
    ffmpeg that stops mid-way is reported by a later append or by close, as an
    OutputPathError naming the movie, and leaves no file under the final name."""
    path = tmp_path / "q.mp4"
    fs = frames(6)
    with MovieWriter(path, fps=12, queue_frames=1) as mw:
        for f in fs:
            mw.append(f)
            f[:] = 0                                  # the queued copy is not touched
    _, got = decode(path)
    assert len(got) == 6
    assert got[5][:, -5:, 0].mean() > 150 and got[0][:, -5:, 0].mean() < 60
    with MovieWriter(tmp_path / "y.mp4") as mw:
        f = fs[0]
        mw.append(f, rgb_to_yuv420p_numpy(f))          # planes given: queued as they are
        with pytest.raises(ParameterError, match="yuv planes"):
            mw.append(f, np.zeros(10, dtype=np.uint8))
    _, got = decode(tmp_path / "y.mp4")
    assert len(got) == 1
    with pytest.raises(ParameterError, match="'queue_frames'"):
        MovieWriter(tmp_path / "z.mp4", queue_frames=0)

    broken = tmp_path / "broken.mp4"
    mw = MovieWriter(broken, queue_frames=1)
    mw.append(frames(1)[0])
    mw._proc.kill()
    mw._proc.wait()
    with pytest.raises(OutputPathError, match="broken.mp4"):
        for f in frames(50):
            mw.append(f)
        mw.close()
    assert mw.close() is None
    assert not broken.exists() and not list(tmp_path.glob(".broken*"))


def test_yuv420p_planes_are_bt601_limited_range(ti_cpu):
    """The movie's planes: luma per pixel and chroma per 2 x 2 block within one code of
    BT.601's real-valued limited-range formulas (Y = 16 + 219 E'y, Cb = 128 + 224 E'pb,
    ...); the Taichi kernel gives the numpy reference's bytes; odd sizes are refused."""
    rng = np.random.default_rng(3)
    f = rng.integers(0, 256, (32, 48, 3), dtype=np.uint8)
    f[:2, :2] = 0
    f[:2, 2:4] = 255                                  # black and white blocks
    ref = rgb_to_yuv420p_numpy(f)
    assert ref.shape == (yuv420p_size(32, 48),) == (32 * 48 * 3 // 2,)
    y, cb, cr = ref[:32 * 48].reshape(32, 48), ref[32 * 48:32 * 48 + 16 * 24], ref[32 * 48 + 16 * 24:]
    rgb = f.astype(float) / 255
    ey = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert np.abs(y - (16 + 219 * ey)).max() <= 1.0
    m = rgb.reshape(16, 2, 24, 2, 3).mean(axis=(1, 3))
    my = 0.299 * m[..., 0] + 0.587 * m[..., 1] + 0.114 * m[..., 2]
    assert np.abs(cb - (128 + 224 * (m[..., 2] - my) / 1.772).ravel()).max() <= 1.0
    assert np.abs(cr - (128 + 224 * (m[..., 0] - my) / 1.402).ravel()).max() <= 1.0
    assert (y[0, 0], cb[0], cr[0], y[0, 2], cb[1], cr[1]) == (16, 128, 128, 235, 128, 128)
    assert np.array_equal(rgb_to_yuv420p(f), ref)     # the kernel (the runtime is up)
    out = np.zeros_like(ref)
    assert rgb_to_yuv420p(f, out) is out and np.array_equal(out, ref)
    with pytest.raises(ParameterError, match="yuv planes"):
        rgb_to_yuv420p(f, out[:-1])                   # planes of the wrong size are refused
    with pytest.raises(ParameterError, match="even"):
        rgb_to_yuv420p(np.zeros((3, 4, 3), dtype=np.uint8))


def test_movie_colours_decode_to_the_frame_colours(tmp_path):
    """Flat patches of colours like the palette's, and pure red and blue, come back within
    2.5 codes (measured: at most 2): planes, matrix and range are the ones the decoder
    reads."""
    colours = [(30, 60, 160), (255, 230, 60), (230, 40, 110), (20, 20, 20), (250, 250, 250),
               (0, 0, 255), (255, 0, 0)]
    f = np.zeros((64, 16 * len(colours), 3), dtype=np.uint8)
    for k, c in enumerate(colours):
        f[:, 16 * k:16 * (k + 1)] = c
    path = tmp_path / "c.mp4"
    with MovieWriter(path, fps=10) as mw:
        for _ in range(3):
            mw.append(f)
    _, got = decode(path)
    for k, c in enumerate(colours):
        patch = got[1][8:-8, 16 * k + 4:16 * (k + 1) - 4].reshape(-1, 3).astype(int)
        assert np.abs(patch.mean(axis=0) - c).max() <= 2.5, (c, patch.mean(axis=0))


def test_png_is_atomic_and_reproducible(tmp_path):
    f = frames(3)[1]
    a, b = write_png(tmp_path / "a.png", f), write_png(tmp_path / "b.png", f)
    assert a.read_bytes() == b.read_bytes()
    assert np.array_equal(iio.imread(a), f)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]
    mask = os.umask(0)
    os.umask(mask)
    assert a.stat().st_mode & 0o777 == 0o666 & ~mask         # not mkstemp's 0600
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    with pytest.raises(OutputPathError):
        write_png(blocker / "c.png", f)


def fake_states(lattice, until=0.05, step=0.001, eps_th=0.03):
    """States on a fake loading path: beams stretch with the strain and break in turn."""
    rng = np.random.default_rng(0)
    threshold = rng.uniform(0.3, 2.0, lattice.n_beams) * until
    n, b = lattice.n_polygons, lattice.n_beams
    free = ~lattice.polygon_boundary
    for k in range(int(round(until / step)) + 1):
        s = k * step
        broken = threshold < s
        u = -s * (lattice.polygon_centroid - lattice.L / 2) * free[:, None]
        yield SimpleNamespace(strain=s, displacement=u, rotation=np.zeros(n), broken=broken,
                              beam_strain=np.where(broken, np.nan, eps_th * s / until * np.ones(b)),
                              broken_fraction=float(broken.mean()))


def drive(live, states):
    """What the run loop does: update at the first step whose strain >= next_strain()."""
    with live:
        for st in states:
            if st.strain >= live.next_strain():
                live.update(st)
    return live


def test_live_output_movie_and_snapshots(ti_cpu, lattice, tmp_path):
    movie = tmp_path / "run.mp4"
    live = LiveOutput(lattice, 0.03, movie=movie, frame_every=0.01, mode="strain",
                      snapshot_at=(0.02, 0.035), snapshot_dir=tmp_path / "stills", until=0.05)
    live.prepare()                               # compiles; writes nothing yet
    assert live.n_frames == 0 and not movie.exists()
    drive(live, fake_states(lattice))
    assert live.n_frames == 6                    # strains 0, 0.01, ..., 0.05
    assert math.isinf(live.next_strain())
    meta, got = decode(movie)
    assert len(got) == 6 and {g.shape for g in got} == {(256, 256, 3)}
    names = sorted(p.name for p in (tmp_path / "stills").iterdir())
    assert names == sorted([snapshot_name("strain", 0.02), snapshot_name("strain", 0.035)])
    still = iio.imread(tmp_path / "stills" / snapshot_name("strain", 0.02))
    assert still.shape[0] == 256 and still.shape[1] > 256          # with the colour bar


def test_prepare_compiles_what_the_run_draws_with(ti_cpu, lattice, tmp_path, monkeypatch):
    """After prepare(), movie frames and stills are drawn without compiling a kernel (the
    first frame of a movie would otherwise compile the yuv420p drawing inside the run)."""
    from taichi.lang import kernel_impl
    live = LiveOutput(lattice, 0.03, movie=tmp_path / "m.mp4", frame_every=0.01, mode="strain",
                      snapshot_at=(0.02,), snapshot_dir=tmp_path, until=0.03)
    live.prepare()
    compiled = []
    materialize = kernel_impl.Kernel.materialize

    def counted(self, key=None, args=None, arg_features=None):     # called at every launch
        if (key or (self.func, 0, self.autodiff_mode)) not in self.compiled_kernels:
            compiled.append(self.func.__name__)
        return materialize(self, key=key, args=args, arg_features=arg_features)

    monkeypatch.setattr(kernel_impl.Kernel, "materialize", counted)
    drive(live, fake_states(lattice, until=0.03))
    assert live.n_frames == 4 and len(live.written) == 1
    assert compiled == [], compiled


def test_default_frame_interval_and_identical_stills(ti_cpu, lattice, tmp_path):
    outs = []
    for k in range(2):
        d = tmp_path / f"s{k}"
        live = LiveOutput(lattice, 0.03, movie=d / "m.mp4", mode="fragments", snapshot_at=[0.04],
                          snapshot_dir=d, until=0.01 * 2)
        with pytest.raises(ParameterError, match="beyond 'until'"):
            live.validate()
        live = LiveOutput(lattice, 0.03, movie=d / "m.mp4", mode="fragments", snapshot_at=[0.015],
                          snapshot_dir=d, until=0.02)
        drive(live, fake_states(lattice, until=0.02, step=0.0001))
        assert live.frame_every == pytest.approx(0.02 / 200)
        assert live.n_frames == 201
        outs.append((d / snapshot_name("fragments", 0.015)).read_bytes())
    assert outs[0] == outs[1]


def test_bad_live_settings_fail_before_the_run(lattice, tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    bad = [
        (dict(mode="heatmap"), ParameterError, r"'mode'.*strain, cracks, fragments, lattice"),
        (dict(movie=blocker / "m.mp4"), OutputPathError, "movie file"),
        (dict(movie=tmp_path / "m.avi"), ParameterError, "mp4"),
        (dict(snapshot_at=[0.01], snapshot_dir=blocker / "d"), OutputPathError, "snapshot directory"),
        # a folder that exists and passes os.access (for root) but refuses new files
        (dict(snapshot_at=[0.01], snapshot_dir=Path("/proc")), OutputPathError, r"'/proc/strain_eps.*"
         "cannot be written"),
        (dict(movie=Path("/proc/m.mp4")), OutputPathError, "movie file '/proc/m.mp4' cannot be written"),
        (dict(snapshot_at=[0.06]), ParameterError, r"'snapshot_at' = 0.06 is beyond 'until' = 0.05"),
        (dict(snapshot_at=[-0.01]), ParameterError, "snapshot_at"),
        (dict(movie=tmp_path / "m.mp4", frame_every=0.0), ParameterError, "frame_every"),
        (dict(movie=tmp_path / "m.mp4", fps=-1), ParameterError, "'fps'"),
        (dict(width=101), ParameterError, "'width'"),
    ]
    for kw, exc, match in bad:
        kw.setdefault("until", 0.05)
        live = LiveOutput(lattice, 0.03, **kw)
        with pytest.raises(exc, match=match):
            live.validate()
    assert not list(tmp_path.glob("*.mp4"))
    no_until = LiveOutput(lattice, 0.03, movie=tmp_path / "m.mp4")
    with pytest.raises(ParameterError, match="frame_every"):
        no_until.validate()
    idle = LiveOutput(lattice, 0.03, until=0.05).validate()
    assert math.isinf(idle.next_strain())


def test_frames_follow_the_strain_without_duplicates(ti_cpu, lattice, tmp_path):
    """States a hair below or past each frame's strain, and steps that jump over several
    frames: one frame per due strain, never two for one state."""
    live = LiveOutput(lattice, 0.03, movie=tmp_path / "m.mp4", frame_every=0.01, until=0.05).validate()
    states = list(fake_states(lattice, until=0.05, step=0.001))
    strains = [0.0, 0.01 - 1e-13, 0.0100001, 0.015, 0.0399999999999, 0.05]
    seen = []
    for s in strains:
        st = min(states, key=lambda x: abs(x.strain - s))
        st.strain = s
        if s >= live.next_strain():
            live.update(st)
            seen.append(s)
    live.close()
    assert seen == [0.0, 0.01 - 1e-13, 0.0399999999999, 0.05]
    assert live.n_frames == 4


def test_a_movie_of_very_many_frames_is_warned_about(lattice, tmp_path, caplog):
    with caplog.at_level("WARNING", logger="taichi_shrink.viz.movie"):
        LiveOutput(lattice, 0.03, movie=tmp_path / "a.mp4", until=0.05).validate().close()
        assert "frame_every" not in caplog.text
        LiveOutput(lattice, 0.03, movie=tmp_path / "b.mp4", until=0.05, frame_every=1e-6).validate().close()
    assert "'frame_every' = 1e-06 gives a movie of up to 50001 frames" in caplog.text


def test_an_interrupted_run_leaves_a_playable_movie_and_no_temporary(ti_cpu, tmp_path):
    """A run stopped half-way (an interrupt, an instability) still closes its live output:
    the movie holds the frames drawn so far as a whole MP4 under its name, and no
    temporary file of ffmpeg's is left in the folder."""
    from taichi_shrink.simulation import Simulation
    sim = Simulation(Params(L=6, until=0.004, strain_rate=5.0))
    live = LiveOutput(sim.lattices[0], sim.specs[0].eps_th, movie=tmp_path / "m.mp4", frame_every=0.0004,
                      until=0.004)
    live.prepare()
    with pytest.raises(KeyboardInterrupt):
        sim.run(observers=[live, Interrupt(0.0021)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.mp4"]
    _, frames = decode(tmp_path / "m.mp4")
    assert len(frames) == live.n_frames == 6           # strains 0, 0.0004, ..., 0.002
