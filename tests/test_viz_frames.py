"""Frames on a tiny layer with a known state: the pixel at a beam's midpoint, boundary
polygons, fragment colours, cracks, displaced and rotated polygons, determinism."""

import numpy as np
import pytest

import taichi_shrink.runtime as runtime
from taichi_shrink.errors import ParameterError
from taichi_shrink.lattice import build_lattice
from taichi_shrink.params import Params
from taichi_shrink.viz.palette import COLORS, strain_colors
from workers import THREADS

L = 8
EPS_TH = 0.03


@pytest.fixture(scope="module")
def ti_cpu():
    return runtime.init(arch="cpu", threads=THREADS, precision="f64")


@pytest.fixture(scope="module")
def lattice():
    return build_lattice(Params(L=L, a=0.8, seed=1))


@pytest.fixture(scope="module")
def eps_th(lattice):
    rng = np.random.default_rng(7)
    return EPS_TH * rng.uniform(0.7, 1.3, lattice.n_beams)


@pytest.fixture(scope="module")
def renderer(ti_cpu, lattice, eps_th):
    from taichi_shrink.viz.frames import FrameRenderer
    return FrameRenderer(lattice, eps_th)


def seg_distance(points, a, b):
    """(P, S) distances from points (P, 2) to segments a -> b (S, 2)."""
    d = b - a
    t = np.einsum("psk,sk->ps", points[:, None, :] - a[None], d) / np.maximum((d * d).sum(1), 1e-30)
    t = np.clip(t, 0, 1)
    near = a[None] + t[..., None] * d[None]
    return np.hypot(*(points[:, None, :] - near).transpose(2, 0, 1))


def pixel_of(fr, xy):
    """(k, 2) sample points [cm] -> their pixel (row, column) and the pixel centres [pixels]."""
    px = fr.to_pixels(xy)
    ij = np.floor(px).astype(int)
    return ij[:, 1], ij[:, 0], ij + 0.5


def label_box(fr):
    """Pixels under the text label (top-left corner)."""
    return (int(fr.font_size * 2.5), int(fr.width * 0.75))


def outside_label(fr, rows, cols):
    h, w = label_box(fr)
    return ~((rows < h) & (cols < w))


def test_default_size_and_bad_arguments(ti_cpu, lattice, renderer):
    from taichi_shrink.viz.frames import FrameRenderer, default_width
    assert renderer.width == renderer.height == 256
    assert default_width(80) == 1024 and default_width(8) == 256 and default_width(100) == 1024
    img = renderer.render("cracks")
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    with pytest.raises(ParameterError, match=r"'mode'.*strain, cracks, fragments, lattice"):
        renderer.render("heatmap")
    with pytest.raises(ParameterError, match="beam_strain"):
        renderer.render("strain")
    with pytest.raises(ParameterError, match="displacement"):
        renderer.render("cracks", displacement=np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="'width'"):
        FrameRenderer(lattice, EPS_TH, width=257)


def test_strain_mode_beam_midpoints_carry_the_palette_colour(renderer, lattice, eps_th):
    rng = np.random.default_rng(3)
    ratio = rng.uniform(-0.2, 1.2, lattice.n_beams)
    broken = rng.random(lattice.n_beams) < 0.25
    beam_strain = np.where(broken, np.nan, ratio * eps_th)
    img = renderer.render("strain", broken=broken, beam_strain=beam_strain, strain=0.01)

    c = lattice.polygon_centroid
    a, b = renderer.to_pixels(c[lattice.beam_i]), renderer.to_pixels(c[lattice.beam_j])
    mid = 0.5 * (c[lattice.beam_i] + c[lattice.beam_j])
    rows, cols, centre = pixel_of(renderer, mid)
    dist = seg_distance(centre, a, b)                   # (beam, beam)
    r = renderer._line_width("beam") / 2 + 0.5
    intact = ~broken
    checked_intact = checked_broken = 0
    for k in range(lattice.n_beams):
        others = intact.copy()
        others[k] = False
        clear = dist[k, others].min() > r + 0.5         # no other beam reaches this pixel
        if not clear or not outside_label(renderer, rows[k], cols[k]):
            continue
        got = img[rows[k], cols[k]].tolist()
        if intact[k]:
            assert got == strain_colors(np.clip(ratio[k], 0, 1)).tolist(), k
            checked_intact += 1
        else:
            assert got == list(COLORS["polygon_blue"]), k     # a gap: the blue layer shows
            checked_broken += 1
    assert checked_intact > 0.6 * intact.sum() and checked_broken > 0.6 * broken.sum()


def test_lattice_mode_boundary_polygons_are_red(renderer, lattice):
    img = renderer.render("lattice")
    c = lattice.polygon_centroid
    ends = renderer._segments_px(renderer._verts, renderer._verts[renderer._vert_next])
    beams = renderer._segments_px(c[lattice.beam_i], c[lattice.beam_j])
    lines = np.concatenate([ends, beams])
    r_max = max(renderer._line_width("outline"), renderer._line_width("network")) / 2 + 0.5
    seen = np.zeros(lattice.n_polygons, dtype=bool)
    for p in range(lattice.n_polygons):
        v = lattice.polygon(p)
        pts = c[p] + 0.55 * (v - c[p])                  # between the beams, inside the polygon
        rows, cols, centre = pixel_of(renderer, pts)
        d = seg_distance(centre, lines[:, :2], lines[:, 2:]).min(1)
        ok = (d > r_max + 0.5) & outside_label(renderer, rows, cols)
        want = COLORS["boundary_red"] if lattice.polygon_boundary[p] else COLORS["free"]
        for i, j in zip(rows[ok], cols[ok]):
            assert img[i, j].tolist() == list(want), p
        seen[p] = ok.any()
    assert seen[lattice.polygon_boundary].mean() > 0.9
    # the beam network is drawn: the pixel at an interior beam's midpoint is beam-blue
    mid = 0.5 * (c[lattice.beam_i] + c[lattice.beam_j])
    rows, cols, _ = pixel_of(renderer, mid)
    ok = outside_label(renderer, rows, cols)
    hits = (img[rows[ok], cols[ok]] == COLORS["beam"]).all(-1)
    assert hits.mean() > 0.8


def quadrant_cracks(lattice):
    """Broken beams: those crossing x = L/2 or y = L/2, and all beams of one polygon."""
    c = lattice.polygon_centroid
    i, j = lattice.beam_i, lattice.beam_j
    broken = ((c[i, 0] < L / 2) != (c[j, 0] < L / 2)) | ((c[i, 1] < L / 2) != (c[j, 1] < L / 2))
    free = np.flatnonzero(~lattice.polygon_boundary)
    lone = free[len(free) // 3]
    broken |= (i == lone) | (j == lone)
    return broken, lone


def test_fragments_have_one_colour_each_distinct_from_neighbours(renderer, lattice):
    from taichi_shrink.viz.frames import fragment_labels
    broken, lone = quadrant_cracks(lattice)
    labels, n = fragment_labels(lattice, broken)
    assert n >= 5 and labels[lone] >= 0 and (labels == labels[lone]).sum() == 1
    assert (labels[lattice.polygon_boundary] == -1).all()
    img = renderer.render("fragments", broken=broken)
    rows, cols, _ = pixel_of(renderer, lattice.polygon_centroid)
    colour = img[rows, cols].astype(int)
    colour_id = (colour[:, 0] << 16) | (colour[:, 1] << 8) | colour[:, 2]
    visible = outside_label(renderer, rows, cols)
    wall = lattice.polygon_boundary
    assert (colour[wall & visible] == COLORS["wall"]).all()
    for f in range(n):
        members = (labels == f) & visible
        assert len(set(colour_id[members].tolist())) <= 1
    fi, fj = labels[lattice.beam_i], labels[lattice.beam_j]
    touching = (fi >= 0) & (fj >= 0) & (fi != fj)
    assert touching.any()
    pair = visible[lattice.beam_i] & visible[lattice.beam_j] & touching
    assert (colour_id[lattice.beam_i[pair]] != colour_id[lattice.beam_j[pair]]).all()
    assert not np.isin(colour_id[~wall & visible],
                       [(COLORS["wall"][0] << 16) | (COLORS["wall"][1] << 8) | COLORS["wall"][2]]).any()


def test_cracks_mode_draws_the_shared_edges_of_broken_beams(renderer, lattice):
    broken, _ = quadrant_cracks(lattice)
    img = renderer.render("cracks", broken=broken)
    e = lattice.beam_edge
    mid = 0.5 * (e[:, 0] + e[:, 1])
    rows, cols, centre = pixel_of(renderer, mid)
    ok = outside_label(renderer, rows, cols)
    crack = (img[rows, cols] == COLORS["crack"]).all(-1)
    assert crack[broken & ok].all()
    # intact edges between free polygons show the light layer, unless a crack passes by
    be = renderer._segments_px(e[broken, 0], e[broken, 1])
    far = seg_distance(centre, be[:, :2], be[:, 2:]).min(1) > renderer._line_width("crack") / 2 + 1
    free_pair = ~lattice.polygon_boundary[lattice.beam_i] & ~lattice.polygon_boundary[lattice.beam_j]
    sel = ~broken & free_pair & far & ok
    assert sel.sum() > 10
    assert (img[rows[sel], cols[sel]] == COLORS["layer"]).all()


def inside_convex(points, poly, margin):
    """Points at least ``margin`` inside the convex polygon (any orientation)."""
    n = len(poly)
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    sgn = 1.0 if area > 0 else -1.0
    ok = np.ones(len(points), dtype=bool)
    for k in range(n):
        a, b = poly[k], poly[(k + 1) % n]
        ed = b - a
        cross = ed[0] * (points[:, 1] - a[1]) - ed[1] * (points[:, 0] - a[0])
        ok &= sgn * cross / np.hypot(*ed) >= margin
    return ok


@pytest.mark.parametrize("move", ["shift", "rotate"])
def test_polygons_are_drawn_displaced_and_rotated(renderer, lattice, move):
    n = lattice.n_polygons
    free = np.flatnonzero(~lattice.polygon_boundary)
    p = free[len(free) // 2]
    u, phi = np.zeros((n, 2)), np.zeros(n)
    if move == "shift":
        u[p] = (0.45, -0.2)
    else:
        phi[p] = np.pi / 4
    img = renderer.render("cracks", displacement=u, rotation=phi)
    verts_px = renderer.to_pixels(renderer.moved_vertices(u, phi))
    old_px = renderer.to_pixels(renderer._verts)
    off = lattice.polygon_vert_offset
    new_poly, old_poly = verts_px[off[p]:off[p + 1]], old_px[off[p]:off[p + 1]]
    # expected by direct geometry: the vertex rotated about the centroid and shifted
    c = lattice.polygon_centroid[p]
    rel = lattice.polygon(p) - c
    rot = np.array([[np.cos(phi[p]), -np.sin(phi[p])], [np.sin(phi[p]), np.cos(phi[p])]])
    assert np.allclose(renderer.to_pixels(c + u[p] + rel @ rot.T), new_poly)
    y, x = np.mgrid[0:renderer.height, 0:renderer.width] + 0.5
    pts = np.stack([x.ravel(), y.ravel()], 1)
    in_new = inside_convex(pts, new_poly, 0.01)
    for q in range(p + 1, n):              # where polygons overlap, the higher id is drawn
        in_new &= ~inside_convex(pts, old_px[off[q]:off[q + 1]], -1.0)
    in_old_only = inside_convex(pts, old_poly, 1.0) & ~inside_convex(pts, new_poly, -1.0)
    flat = img.reshape(-1, 3)
    assert in_new.sum() > 50 and in_old_only.sum() > 20
    assert (flat[in_new] == COLORS["layer"]).all()
    assert (flat[in_old_only] == COLORS["background"]).all()   # the place it left is empty


def test_crack_lines_follow_both_polygons(renderer, lattice):
    n = lattice.n_polygons
    k = int(np.flatnonzero(~lattice.polygon_boundary[lattice.beam_i] & ~lattice.polygon_boundary[lattice.beam_j])[0])
    u = np.zeros((n, 2))
    u[lattice.beam_i[k]] = (0.1, 0.0)
    e = renderer.crack_edges(np.array([k]), u, np.zeros(n))
    assert np.allclose(e[0], lattice.beam_edge[k] + (0.05, 0.0))


def test_frames_are_identical_for_identical_inputs(renderer, lattice, eps_th):
    rng = np.random.default_rng(11)
    kw = dict(displacement=rng.normal(0, 0.05, (lattice.n_polygons, 2)),
              rotation=rng.normal(0, 0.05, lattice.n_polygons),
              broken=rng.random(lattice.n_beams) < 0.3,
              beam_strain=rng.uniform(0, EPS_TH, lattice.n_beams), strain=0.0123)
    for mode in ("strain", "cracks", "fragments", "lattice"):
        a = renderer.render(mode, **kw)
        b = renderer.render(mode, **kw)
        assert np.array_equal(a, b), mode


@pytest.mark.parametrize("method", ["bands", "atomic"])
def test_movie_planes_are_the_frame_in_yuv420p(renderer, lattice, method):
    """The yuv420p planes drawn with a frame (resolved band by band, or converted after
    the atomic drawing), label included, are the numpy conversion of the frame."""
    from taichi_shrink.viz.yuv import rgb_to_yuv420p_numpy, yuv420p_size
    rng = np.random.default_rng(5)
    kw = dict(displacement=rng.normal(0, 0.05, (lattice.n_polygons, 2)),
              rotation=rng.normal(0, 0.05, lattice.n_polygons),
              broken=rng.random(lattice.n_beams) < 0.3,
              beam_strain=rng.uniform(0, EPS_TH, lattice.n_beams), strain=0.0123)
    renderer.raster.method = method
    try:
        for mode in ("strain", "fragments"):
            planes = np.zeros(yuv420p_size(renderer.height, renderer.width), dtype=np.uint8)
            img = renderer.render(mode, yuv=planes, **kw)
            assert np.array_equal(img, renderer.render(mode, **kw))
            assert np.array_equal(planes, rgb_to_yuv420p_numpy(img)), mode
    finally:
        renderer.raster.method = "bands"
    with pytest.raises(ParameterError, match="colour bar"):
        renderer.render("strain", yuv=planes, colorbar=True, **kw)
    with pytest.raises(ParameterError, match="yuv"):
        renderer.render("strain", yuv=planes[:-1], **kw)


def test_label_and_colour_bar(renderer, lattice, eps_th):
    bs = np.zeros(lattice.n_beams)
    plain = renderer.render("strain", beam_strain=bs, strain=0.0)
    other = renderer.render("strain", beam_strain=bs, strain=0.0421, broken_fraction=0.5)
    h, w = label_box(renderer)
    diff = (plain != other).any(-1)
    assert diff.any() and not diff[h:, :].any() and not diff[:, w:].any()   # only the label changes
    bar = renderer.render("strain", beam_strain=bs, colorbar=True)
    assert bar.shape[0] == 256 and bar.shape[1] > 256 and bar.shape[1] % 2 == 0
    assert np.array_equal(bar[:, :256], plain)
    strip = bar[:, 256:]
    # the palette's ends appear in the bar: yellow low, black high
    assert (strip == strain_colors(0.0)).all(-1).any() and (strip == [0, 0, 0]).all(-1).any()


def test_kernel_geometry_matches_the_numpy_reference(renderer, lattice):
    """The rasterizer moves vertices and anchored segments in its kernels (f32); the numpy
    geometry of FrameRenderer (f64) is the reference."""
    rng = np.random.default_rng(21)
    n, b = lattice.n_polygons, lattice.n_beams
    u = rng.normal(0, 0.1, (n, 2))
    phi = rng.normal(0, 0.2, n)
    broken = rng.random(b) < 0.4
    renderer.render("cracks", displacement=u, rotation=phi, broken=broken)
    R = renderer.raster
    got = R.vert_pos.to_numpy()
    assert np.allclose(got, renderer.to_pixels(renderer.moved_vertices(u, phi)), atol=2e-3)
    k = np.flatnonzero(broken)
    e = renderer.crack_edges(k, u, phi)
    want = np.concatenate([renderer.to_pixels(e[:, 0]), renderer.to_pixels(e[:, 1])], axis=1)
    assert R.n_segments == len(k)
    assert np.allclose(R.segment_ends.to_numpy()[:len(k)], want, atol=2e-3)
    renderer.render("strain", displacement=u, rotation=phi, broken=broken, beam_strain=np.zeros(b))
    c = renderer.moved_centroids(u)
    intact = np.flatnonzero(~broken)
    want = np.concatenate([renderer.to_pixels(c[lattice.beam_i[intact]]),
                           renderer.to_pixels(c[lattice.beam_j[intact]])], axis=1)
    assert np.allclose(R.segment_ends.to_numpy()[:len(intact)], want, atol=2e-3)
    # unmoved: the kernels land exactly on the rest geometry
    renderer.render("cracks", broken=broken)
    assert np.array_equal(R.vert_pos.to_numpy(), renderer.to_pixels(lattice.polygon_verts).astype(np.float32))


def test_label_text_is_freetypes_rendering_composed_from_cached_runs():
    """The label is composed from runs rendered by FreeType once each: the same glyphs as
    FreeType's rendering of the whole string (same ink, height, width within a pixel), and
    a changed digit changes only the columns of that digit (numbers do not jitter)."""
    from taichi_shrink.viz.frames import _font, _runs, text_bitmap
    assert _runs("ε = 0.01   a 12 %") == ["ε = ", "0", ".", "0", "1", "   a ", "1", "2", " %"]
    font = _font()
    for size in (10, 18, 36):
        text = f"ε = 0.04213   broken 37.50 %"
        font.set_size(float(size), 72.0)
        font.set_text(text, 0.0)
        font.draw_glyphs_to_bitmap(antialiased=True)
        whole = np.asarray(font.get_image(), dtype=np.int64)
        mine, base = text_bitmap(text, size)
        assert mine.shape[0] == whole.shape[0] and abs(mine.shape[1] - whole.shape[1]) <= 1
        assert abs(int(mine.astype(np.int64).sum()) - int(whole.sum())) <= 0.002 * whole.sum()
        assert 0 < base <= mine.shape[0]
        other, base2 = text_bitmap(text.replace("0.04213", "0.04913"), size)
        assert other.shape == mine.shape and base2 == base
        cols = np.flatnonzero((other != mine).any(axis=0))
        digit = text_bitmap("0", size)[0].shape[1]
        assert cols.size and cols.max() - cols.min() < digit      # only the changed digit's columns
