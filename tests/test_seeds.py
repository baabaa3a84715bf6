"""User-supplied Voronoi seeds: formats, ordering, and clear errors for bad files."""

import numpy as np
import pytest

from taichi_shrink import InputFileError, Params
from taichi_shrink.lattice import build_lattice, random_seeds, seed_streams


@pytest.fixture()
def pts():
    return random_seeds(6, 0.7, seed_streams(3)[0])


@pytest.mark.parametrize("fmt", ["npy", "csv", "txt"])
def test_formats_give_the_same_lattice(tmp_path, pts, fmt):
    f = tmp_path / f"seeds.{fmt}"
    if fmt == "npy":
        np.save(f, pts)
    else:
        np.savetxt(f, pts, delimiter="," if fmt == "csv" else " ", fmt="%.17g")
    lat = build_lattice(Params(L=6, seeds=str(f)))
    ref = build_lattice(Params(L=6, a=0.7, seed=3))
    np.testing.assert_array_equal(lat.seeds, ref.seeds)
    np.testing.assert_array_equal(lat.beam_i, ref.beam_i)
    np.testing.assert_allclose(lat.polygon_area, ref.polygon_area, rtol=0, atol=1e-14)


def test_polygons_numbered_in_seed_order(tmp_path, pts):
    perm = np.random.default_rng(0).permutation(len(pts))
    f = tmp_path / "s.npy"
    np.save(f, pts[perm])
    lat = build_lattice(Params(L=6, seeds=str(f)))
    # polygon k contains seed k: its centroid is nearer seed k than any other seed
    d = np.linalg.norm(lat.polygon_centroid[:, None, :] - lat.seeds[None, :, :], axis=2)
    assert np.array_equal(np.argmin(d, axis=1), np.arange(len(pts)))
    np.testing.assert_array_equal(lat.seeds, pts[perm])


@pytest.mark.parametrize("content, words", [
    (None, "does not exist"),
    ("1,2,3\n4,5,6\n", "shape"),
    ("hello,world\n", "cannot be read"),
    ("1,1\n7,2\n", "outside the sample"),
    ("1,1\n1,1\n2,2\n", "duplicate"),
])
def test_bad_seed_files(tmp_path, content, words):
    f = tmp_path / "bad.csv"
    if content is not None:
        f.write_text(content)
    with pytest.raises(InputFileError) as exc:
        build_lattice(Params(L=6, seeds=str(f)))
    assert words in str(exc.value) and str(f) in str(exc.value)


def test_unknown_format(tmp_path):
    f = tmp_path / "s.dat"
    f.write_text("1 1\n2 2\n")
    with pytest.raises(InputFileError, match="unknown format"):
        build_lattice(Params(L=6, seeds=str(f)))
