"""``taichi-shrink render`` from a run file alone, end to end on a tiny layer."""

import argparse

import imageio.v3 as iio
import numpy as np
import pytest

import taichi_shrink.runtime as runtime
from taichi_shrink.errors import InputFileError, OutputPathError, ParameterError
from taichi_shrink.lattice import build_lattice
from taichi_shrink.params import Params
from taichi_shrink.runfile import RunData, write_run
from taichi_shrink.viz.cli import add_render_arguments, cmd_render, lattice_from_run, parse_strains
from workers import THREADS

L = 6


@pytest.fixture(scope="module")
def ti_cpu():
    return runtime.init(arch="cpu", threads=THREADS, precision="f64")


@pytest.fixture(scope="module")
def lattice():
    return build_lattice(Params(L=L, a=0.8, seed=4))


@pytest.fixture(scope="module")
def run_file(lattice, tmp_path_factory):
    """A run file with a made-up history: beams break at strains spread over (0.01, 0.05),
    one snapshot stored at strain 0.02."""
    rng = np.random.default_rng(5)
    n, b = lattice.n_polygons, lattice.n_beams
    broken_at = np.where(rng.random(b) < 0.6, rng.uniform(0.01, 0.05, b), np.nan)
    eps_th = np.full(b, 0.03)
    s_broken = np.nan_to_num(broken_at, nan=np.inf) <= 0.02
    snap = {"strain": np.array([0.02]),
            "displacement": rng.normal(0, 0.02, (1, n, 2)),
            "rotation": rng.normal(0, 0.01, (1, n)),
            "beam_strain": np.where(s_broken, np.nan, rng.uniform(0, 0.03, b))[None]}
    data = RunData(
        params={"L": L, "rho": 5.0, "eps_th": 0.03},
        lattice={"seeds": lattice.seeds, "area": lattice.polygon_area, "centroid": lattice.polygon_centroid,
                 "mass": 5.0 * lattice.polygon_area, "inertia": 5.0 * lattice.polygon_inertia_area,
                 "radius": lattice.polygon_radius, "boundary": lattice.polygon_boundary,
                 "vert_offset": lattice.polygon_vert_offset, "verts": lattice.polygon_verts},
        beams={"i": lattice.beam_i, "j": lattice.beam_j, "edge": lattice.beam_edge,
               "l0": lattice.beam_l0, "eps_th": eps_th, "broken_at": broken_at},
        history={"strain": np.linspace(0, 0.05, 11), "broken": np.zeros(11)},
        snapshots=snap, attrs={"final_strain": 0.05})
    path = tmp_path_factory.mktemp("run") / "run.h5"
    write_run(path, data)
    return path, data


def parse(*argv):
    parser = argparse.ArgumentParser(prog="taichi-shrink render")
    add_render_arguments(parser)
    return parser.parse_args([str(a) for a in argv])


def test_lattice_round_trips_through_the_run_file(lattice, run_file):
    from taichi_shrink.runfile import read_run
    again = lattice_from_run(read_run(run_file[0]))
    assert again.L == L and again.n_beams == lattice.n_beams
    assert np.array_equal(again.polygon_verts, lattice.polygon_verts)
    assert np.array_equal(again.beam_edge, lattice.beam_edge)
    assert np.allclose(again.polygon_inertia_area, lattice.polygon_inertia_area)


@pytest.mark.parametrize("mode", ["fragments", "cracks", "lattice"])
def test_render_modes_from_broken_at(ti_cpu, lattice, run_file, tmp_path, mode):
    from taichi_shrink.viz.frames import FrameRenderer
    path, data = run_file
    out = tmp_path / "pics" / f"{mode}.png"
    assert cmd_render(parse(path, "--at", 0.03, "--mode", mode, "--out", out, "--width", 192)) == 0
    img = iio.imread(out)
    broken = np.nan_to_num(data.beams["broken_at"], nan=np.inf) <= 0.03
    want = FrameRenderer(lattice, 0.03, width=192).render(mode, broken=broken, strain=0.03)
    assert np.array_equal(img, want)


def test_render_strain_needs_a_stored_snapshot(ti_cpu, run_file, tmp_path):
    path, data = run_file
    out = tmp_path / "s.png"
    assert cmd_render(parse(path, "--at", 0.02 + 1e-12, "--mode", "strain", "--out", out, "--colorbar")) == 0
    img = iio.imread(out)
    assert img.shape[0] == 256 and img.shape[1] > 256
    with pytest.raises(ParameterError, match=r"'at' = 0.025.*only at strains 0.02"):
        cmd_render(parse(path, "--at", 0.025, "--mode", "strain", "--out", out))


def test_render_strain_takes_the_first_state_at_or_after_the_strain(ti_cpu, run_file, tmp_path):
    """A snapshot asked for at strain x is the run's first state at or after x, at most one
    step later: with relax steps of 0.001, the snapshot at 0.02 is the state at any x in
    [0.019, 0.02] (and is drawn with its own strain in the label, the image the same as at
    0.02), but not at 0.0205, which the run reached only after it."""
    import dataclasses
    path, data = run_file
    relax = tmp_path / "relax.h5"
    write_run(relax, dataclasses.replace(data, params={**data.params, "protocol": "relax", "relax_step": 0.001}))
    cmd_render(parse(relax, "--at", 0.02, "--mode", "strain", "--out", tmp_path / "a.png"))
    cmd_render(parse(relax, "--at", 0.0195, "--mode", "strain", "--out", tmp_path / "b.png"))
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    with pytest.raises(ParameterError, match=r"'at' = 0.0205.*only at strains 0.02"):
        cmd_render(parse(relax, "--at", 0.0205, "--mode", "strain", "--out", tmp_path / "c.png"))
    assert not (tmp_path / "c.png").exists()


def test_render_is_reproducible(ti_cpu, run_file, tmp_path):
    path, _ = run_file
    for name in ("a.png", "b.png"):
        cmd_render(parse(path, "--at", 0.04, "--out", tmp_path / name))
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


def test_render_bad_inputs(ti_cpu, run_file, tmp_path):
    path, _ = run_file
    out = tmp_path / "x.png"
    with pytest.raises(ParameterError, match=r"'mode' = 'heat'.*strain, cracks, fragments, lattice"):
        cmd_render(parse(path, "--at", 0.02, "--mode", "heat", "--out", out))
    with pytest.raises(ParameterError, match=r"beyond the final strain 0.05"):
        cmd_render(parse(path, "--at", 0.07, "--out", out))
    with pytest.raises(ParameterError, match=r"\.png"):
        cmd_render(parse(path, "--at", 0.02, "--out", tmp_path / "x.jpg"))
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    with pytest.raises(OutputPathError, match="output image"):
        cmd_render(parse(path, "--at", 0.02, "--out", blocker / "x.png"))
    with pytest.raises(InputFileError, match="does not exist"):
        cmd_render(parse(tmp_path / "missing.h5", "--at", 0.02, "--out", out))
    with pytest.raises(ParameterError, match="'width'"):
        cmd_render(parse(path, "--at", 0.02, "--out", out, "--width", 99))
    assert not out.exists()


def test_parse_strains():
    assert parse_strains("0.01, 0.02,") == (0.01, 0.02)
    with pytest.raises(ParameterError, match="snapshot-at"):
        parse_strains("0.01,abc")
    with pytest.raises(ParameterError, match="snapshot-at"):
        parse_strains("-0.1")


def _decode(path):
    import imageio.v2 as iio2
    reader = iio2.get_reader(path, format="FFMPEG")
    try:
        return reader.get_meta_data(), [np.asarray(f, dtype=np.float64) for f in reader]
    finally:
        reader.close()


def test_render_movie_of_the_crack_evolution(ti_cpu, lattice, run_file, tmp_path):
    """``render RUN.h5 --out M.mp4``: a frame at every multiple of --frame-every from 0 to
    the final strain, each the still of its strain (up to the codec's loss: each frame is
    nearer its own strain's still than any other's), at the frame rate asked for."""
    from taichi_shrink.viz.frames import FrameRenderer
    path, data = run_file
    out = tmp_path / "m" / "cracks.mp4"
    assert cmd_render(parse(path, "--mode", "cracks", "--out", out, "--width", 192, "--frame-every", 0.01,
                            "--fps", 12, "-q")) == 0
    meta, frames = _decode(out)
    assert len(frames) == 6 and meta["fps"] == 12 and frames[0].shape == (192, 192, 3)
    renderer = FrameRenderer(lattice, 0.03, width=192)
    broken_at = np.nan_to_num(data.beams["broken_at"], nan=np.inf)
    stills = [renderer.render("cracks", broken=broken_at <= e, strain=e).astype(np.float64)
              for e in 0.01 * np.arange(6)]
    renderer.close()
    for k, f in enumerate(frames):
        err = [np.abs(f - s).mean() for s in stills]
        assert err[k] < 3.0, (k, err)
        # nearer its own still than any still that differs from it by more than the loss
        # (the frames at 0 and 0.01 differ only in their labels: no beam breaks below 0.01)
        apart = [j for j in range(6) if np.abs(stills[j] - stills[k]).mean() > 3.0]
        assert apart and all(err[k] < err[j] for j in apart), (k, err)
    # by default a frame every final strain / 200, as run --movie has
    assert cmd_render(parse(path, "--out", tmp_path / "f.mp4", "--width", 64, "-q")) == 0
    assert len(_decode(tmp_path / "f.mp4")[1]) == 201


def test_render_strain_movie_of_the_stored_states(ti_cpu, lattice, run_file, tmp_path):
    """Mode strain: a frame at each state the run file stores, in the order of their
    strains, each nearest to the still of its own state."""
    import dataclasses
    from taichi_shrink.viz.frames import FrameRenderer
    path, data = run_file
    rng = np.random.default_rng(8)
    n, b = lattice.n_polygons, lattice.n_beams
    strains = np.array([0.03, 0.01, 0.045])                     # stored out of order
    broken_at = np.nan_to_num(data.beams["broken_at"], nan=np.inf)
    beam_strain = np.stack([np.where(broken_at <= e, np.nan, rng.uniform(0, 0.03, b)) for e in strains])
    snap = {"strain": strains, "displacement": rng.normal(0, 0.05, (3, n, 2)),
            "rotation": rng.normal(0, 0.02, (3, n)), "beam_strain": beam_strain}
    many = tmp_path / "many.h5"
    write_run(many, dataclasses.replace(data, snapshots=snap))
    out = tmp_path / "strain.mp4"
    assert cmd_render(parse(many, "--mode", "strain", "--out", out, "--width", 192, "-q")) == 0
    frames = _decode(out)[1]
    assert len(frames) == 3
    renderer = FrameRenderer(lattice, 0.03, width=192)
    stills = [renderer.render("strain", displacement=snap["displacement"][k], rotation=snap["rotation"][k],
                              beam_strain=beam_strain[k], broken=np.isnan(beam_strain[k]),
                              strain=float(strains[k])).astype(np.float64) for k in (1, 0, 2)]
    renderer.close()
    for k, f in enumerate(frames):
        err = [np.abs(f - s).mean() for s in stills]
        assert int(np.argmin(err)) == k, (k, err)
    # a run file without stored states has no strain movie
    bare = tmp_path / "bare.h5"
    write_run(bare, dataclasses.replace(data, snapshots={}))
    with pytest.raises(ParameterError, match=r"'mode' = 'strain'.*stores none.*--snapshot-at"):
        cmd_render(parse(bare, "--mode", "strain", "--out", tmp_path / "n.mp4", "-q"))
    assert not (tmp_path / "n.mp4").exists()


def test_render_movie_bad_inputs_and_interruption(ti_cpu, run_file, tmp_path, monkeypatch):
    path, _ = run_file
    out = tmp_path / "m.mp4"
    for argv, match in [(("--mode", "strain", "--frame-every", 0.01), r"'--frame-every': a movie of mode"),
                        (("--at", 0.02), r"'--at' = 0.02 draws one picture"),
                        (("--colorbar",), r"'--colorbar'"),
                        (("--fps", 0), r"'fps' = 0"),
                        (("--frame-every", -0.01), r"'frame_every' = -0.01")]:
        with pytest.raises(ParameterError, match=match):
            cmd_render(parse(path, "--out", out, "-q", *argv))
    with pytest.raises(ParameterError, match=r"'--at' is missing"):
        cmd_render(parse(path, "--out", tmp_path / "x.png"))
    with pytest.raises(ParameterError, match=r"'--frame-every' is for a movie"):
        cmd_render(parse(path, "--at", 0.02, "--out", tmp_path / "x.png", "--frame-every", 0.01))
    # interrupted half-way: no movie, no temporary file
    from taichi_shrink.viz.frames import FrameRenderer
    real, calls = FrameRenderer.render, []

    def render(self, *a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(FrameRenderer, "render", render)
    with pytest.raises(KeyboardInterrupt):
        cmd_render(parse(path, "--out", out, "--width", 64, "-q"))
    assert len(calls) == 3 and list(tmp_path.iterdir()) == []
