"""The Taichi rasterizer: exact pixel sets of polygons, line coverage, determinism, and the
two parallel drawing methods (bands, atomics) against each other."""

import numpy as np
import pytest

import taichi_shrink.runtime as runtime
from taichi_shrink.errors import ParameterError
from taichi_shrink.lattice import build_lattice
from taichi_shrink.params import Params
from workers import THREADS


@pytest.fixture(scope="module")
def ti_cpu():
    return runtime.init(arch="cpu", threads=THREADS, precision="f64")


@pytest.fixture(scope="module")
def raster_mod(ti_cpu):
    from taichi_shrink.viz import raster
    return raster


def blend(base, top, cov):
    """The rasterizer's integer blend of one channel."""
    return (base * (255 - cov) + top * cov + 127) // 255


def test_pack_unpack_roundtrip(raster_mod):
    rgb = np.array([[0, 0, 0], [255, 255, 255], [12, 200, 7]], dtype=np.uint8)
    packed = raster_mod.pack_rgb(rgb)
    assert packed.tolist() == [0, 0xFFFFFF, (12 << 16) | (200 << 8) | 7]
    assert np.array_equal(raster_mod.unpack_rgb(packed), rgb)


def test_square_covers_exactly_the_pixel_centres_inside(raster_mod):
    # pixel centres lie 0.5 px from the integer edges, beyond the growth (GROW < 0.5)
    r = raster_mod.Rasterizer(16, 12, np.array([0, 4]), 0)
    r.set_polygons(np.array([[2.0, 2.0], [10.0, 2.0], [10.0, 8.0], [2.0, 8.0]]), np.array([0x0000FF]))
    img = r.render(0xFFFFFF)
    blue = (img == [0, 0, 255]).all(-1)
    expect = np.zeros((12, 16), dtype=bool)
    expect[2:8, 2:10] = True
    assert np.array_equal(blue, expect)
    assert (img[~expect] == 255).all()


def test_triangle_pixel_centres(raster_mod):
    tri = np.array([[1.0, 1.0], [14.0, 3.0], [5.0, 11.0]])
    r = raster_mod.Rasterizer(16, 12, np.array([0, 3]), 0)
    r.set_polygons(tri, np.array([0x00FF00]))
    img = r.render(0)
    y, x = np.mgrid[0:12, 0:16] + 0.5
    dist = np.full(x.shape, np.inf)              # signed distance inside (> 0) the triangle
    for k in range(3):
        a, b = tri[k], tri[(k + 1) % 3]
        # the triangle is clockwise in (x right, y down): interior on the right
        cross = (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])
        dist = np.minimum(dist, cross / np.hypot(*(b - a)))
    green = (img == [0, 255, 0]).all(-1)
    grow = raster_mod.GROW
    assert green[dist >= 0].all()                           # every centre inside
    assert not green[dist < -grow * np.sqrt(2) - 1e-3].any()  # none beyond the growth
    assert green[(dist < 0) & (dist > -grow / 2)].all()     # the growth is there


def test_lattice_polygons_tile_the_image_without_pinholes(raster_mod):
    lat = build_lattice(Params(L=6, a=0.8, seed=3))
    s = 97 / 6                                  # an awkward scale: edges off the pixel grid
    verts = np.stack([lat.polygon_verts[:, 0] * s, (6 - lat.polygon_verts[:, 1]) * s], 1)
    r = raster_mod.Rasterizer(97, 97, lat.polygon_vert_offset, 0)
    colors = np.arange(1, lat.n_polygons + 1, dtype=np.int32)
    r.set_polygons(verts, colors)
    img = r.render(0)
    packed = raster_mod.pack_rgb(img)
    assert (packed != 0).all(), "a pixel inside the sample is covered by no polygon"
    # every polygon's centroid pixel carries its colour
    c = np.stack([lat.polygon_centroid[:, 0] * s, (6 - lat.polygon_centroid[:, 1]) * s], 1)
    ij = np.floor(c).astype(int)
    assert np.array_equal(packed[ij[:, 1], ij[:, 0]], colors)


def test_line_coverage_is_the_distance_formula(raster_mod):
    r = raster_mod.Rasterizer(20, 14, np.array([0, 3]), 4)
    r.set_segments(np.array([[3.0, 7.0, 15.0, 7.0]]), 3.0, 0xFF0000)
    img = r.render(0xFFFFFF).astype(int)
    y, x = np.mgrid[0:14, 0:20] + 0.5
    t = np.clip((x - 3.0) / 12.0, 0, 1)
    d = np.hypot(x - (3.0 + 12.0 * t), y - 7.0)
    cov = np.clip(1.5 + 0.5 - d, 0, 1)
    c = np.floor(cov * 255 + 0.5).astype(int)
    assert np.array_equal(img[..., 0], np.full_like(c, 255))
    assert np.array_equal(img[..., 1], blend(255, 0, c))
    # round caps: the pixel beyond an end at distance < r is partly covered
    assert 0 < c[7, 1] < 255 and img[7, 1, 1] < 255


def test_steep_and_diagonal_lines_match_the_formula(raster_mod):
    segs = np.array([[4.3, 2.1, 6.7, 17.2], [2.0, 2.0, 17.5, 16.0], [17.0, 3.0, 5.0, 15.5]])
    r = raster_mod.Rasterizer(20, 20, np.array([0, 3]), 3)
    for seg in segs:
        r.set_segments(seg[None], 2.5, 0x0000FF)
        img = r.render(0xFFFFFF).astype(int)
        y, x = np.mgrid[0:20, 0:20] + 0.5
        p0, p1 = seg[:2], seg[2:]
        d01 = p1 - p0
        t = np.clip(((x - p0[0]) * d01[0] + (y - p0[1]) * d01[1]) / (d01 @ d01), 0, 1)
        d = np.hypot(x - p0[0] - t * d01[0], y - p0[1] - t * d01[1])
        c = np.floor(np.clip(1.25 + 0.5 - d, 0, 1) * 255 + 0.5).astype(int)
        got = 255 - img[..., 0]                 # red falls from 255 with coverage
        want = 255 - blend(255, 0, c)
        # f32 against f64 distances: a coverage may differ by one 8-bit step
        assert np.abs(got - want).max() <= 1
        assert (got[want == 0] == 0).all() and (got[want == 255] == 255).all()


def test_overlapping_lines_keep_the_most_covering(raster_mod):
    r = raster_mod.Rasterizer(20, 20, np.array([0, 3]), 2)
    # a thin red line and a thick blue one crossing it: blue (full coverage) wins
    r.set_segments(np.array([[0.0, 10.0, 20.0, 10.0], [10.0, 0.0, 10.0, 20.0]]),
                   np.array([1.0, 5.0]), np.array([0xFF0000, 0x0000FF]))
    img = r.render(0xFFFFFF)
    assert img[10, 10].tolist() == [0, 0, 255]
    assert img[10, 2].tolist()[1] < 255         # the red line elsewhere


def test_bands_and_atomics_give_identical_pixels(raster_mod):
    lat = build_lattice(Params(L=10, a=0.8, seed=5))
    s = 300 / 10
    rng = np.random.default_rng(1)
    shift = rng.normal(0, 0.08, (lat.n_polygons, 2))        # overlapping, displaced polygons
    v = lat.polygon_verts + np.repeat(shift, np.diff(lat.polygon_vert_offset), axis=0)
    verts = np.stack([v[:, 0] * s, (10 - v[:, 1]) * s], 1)
    c = lat.polygon_centroid * s
    c[:, 1] = 300 - c[:, 1]
    ends = np.concatenate([c[lat.beam_i], c[lat.beam_j]], 1)
    widths = rng.uniform(0.5, 9.0, len(ends))
    colors = rng.integers(0, 1 << 24, len(ends)).astype(np.int32)
    r = raster_mod.Rasterizer(300, 300, lat.polygon_vert_offset, len(ends))
    r.set_polygons(verts, rng.integers(0, 1 << 24, lat.n_polygons).astype(np.int32))
    r.set_segments(ends, widths, colors)
    r.method = "bands"
    a = r.render(0x808080)
    a2 = r.render(0x808080)
    r.method = "atomic"
    b = r.render(0x808080)
    assert np.array_equal(a, a2)
    assert np.array_equal(a, b)
    r.draw(0x808080)                            # the image-field path gives the same pixels
    assert np.array_equal(r.image.to_numpy(), a)


def test_band_overflow_falls_back_to_atomics(raster_mod):
    r = raster_mod.Rasterizer(64, 64, np.array([0, 3]), 40)
    # vertical lines each spanning all 4 bands: 40 * 4 entries > capacity 3 * 41 + 4
    ends = np.array([[1.5 * k, 0.0, 1.5 * k, 64.0] for k in range(40)])
    r.set_segments(ends, 1.0, 0x000000)
    r.method = "bands"
    a = r.render(0xFFFFFF)
    r.method = "atomic"
    assert np.array_equal(a, r.render(0xFFFFFF))


def test_bad_inputs_are_refused(raster_mod):
    r = raster_mod.Rasterizer(8, 8, np.array([0, 3]), 2)
    with pytest.raises(ParameterError, match="capacity"):
        r.set_segments(np.zeros((3, 4)), 1.0, 0)
    with pytest.raises(ParameterError, match="verts"):
        r.set_polygons(np.zeros((4, 2)), np.zeros(1))
    with pytest.raises(ParameterError, match="method"):
        r.method = "magic"
    with pytest.raises(ParameterError, match="finite"):
        r.set_segments(np.array([[0, 0, np.nan, 1.0]]), 1.0, 0)


def test_moved_polygons_and_anchored_segments(raster_mod):
    # a unit square centred at (10, 10) in pixel space, turned by 90 degrees and shifted
    home = np.array([[6.0, 6.0], [14.0, 6.0], [14.0, 14.0], [6.0, 14.0]])
    r = raster_mod.Rasterizer(32, 32, np.array([0, 4]), 2, max_anchored=2)
    r.set_polygon_shapes(home, np.array([[10.0, 10.0]]))
    r.set_anchors(np.array([[10.0, 10.0, 14.0, 10.0], [6.0, 6.0, 14.0, 6.0]]), np.zeros((2, 4), int))
    r.move_polygons(np.array([[5.0, 3.0]]), np.array([np.pi / 2]), np.array([0x00FF00]))
    r.set_anchored_segments(np.array([0]), 1.0, 0xFF0000)
    r.render()
    v = r.vert_pos.to_numpy()
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])               # +90 deg: from +x towards +y
    assert np.allclose(v, (home - 10.0) @ rot.T + 10.0 + (5.0, 3.0), atol=1e-5)
    assert np.allclose(r.segment_ends.to_numpy()[0], [15.0, 13.0, 15.0, 17.0], atol=1e-5)
    with pytest.raises(ParameterError, match="templates out of range"):
        r.set_anchored_segments(np.array([5]), 1.0, 0)
    bare = raster_mod.Rasterizer(8, 8, np.array([0, 3]), 1)
    with pytest.raises(ParameterError, match="set_polygon_shapes"):
        bare.move_polygons(np.zeros((1, 2)), np.zeros(1), np.zeros(1))


@pytest.mark.parametrize("gap, hole", [(0.0, False), (0.4, False), (1.6, True)])
def test_sub_pixel_gaps_leave_no_pinholes(raster_mod, gap, hole):
    # two squares side by side, drifted `gap` pixels apart along a slanted seam
    left = np.array([[2.0, 2.0], [10.3, 2.0], [9.7, 14.0], [2.0, 14.0]])
    right = left[[1, 1, 2, 2]] + np.array([[gap, 0.0], [8.0, 0.0], [8.0, 0.0], [gap, 0.0]])
    r = raster_mod.Rasterizer(24, 16, np.array([0, 4, 8]), 0)
    r.set_polygons(np.concatenate([left, right]), np.array([0xFF0000, 0x0000FF]))
    img = r.render(0xFFFFFF)
    seam_rows = img[3:13, 4:17]                    # rows and columns inside both squares
    assert (seam_rows == 255).all(-1).any() == hole
