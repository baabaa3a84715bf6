"""The strain palette and the fragment colouring (plain numpy, no Taichi)."""

import numpy as np

from taichi_shrink.viz.palette import (FRAGMENT_COLORS, STRAIN_LUT, color_graph, fragment_palette,
                                       strain_colors, strain_ratio)


def luminance(rgb):
    rgb = np.asarray(rgb, dtype=float)
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def test_palette_ends_and_middle():
    yellow, pink, red, black = strain_colors([0.0, 0.35, 0.7, 1.0])
    assert yellow[0] > 200 and yellow[1] > 200 and yellow[2] < 100          # yellow
    assert pink[0] > 200 and pink[2] > 150 and pink[1] < pink[0]             # pink
    assert red[0] > 180 and red[1] < 60 and red[2] < 60                      # red
    assert black.tolist() == [0, 0, 0]


def test_palette_darkens_monotonically_towards_breaking():
    lum = luminance(STRAIN_LUT)
    assert np.all(np.diff(lum) <= 1e-9)


def test_ratio_is_clipped_and_compression_is_undeformed():
    r = strain_ratio(np.array([-0.01, 0.0, 0.015, 0.03, 0.09, np.nan]), 0.03)
    assert np.allclose(r, [0, 0, 0.5, 1, 1, 0])
    assert np.array_equal(strain_colors(-3.0), strain_colors(0.0))
    assert np.array_equal(strain_colors(7.0), strain_colors(1.0))
    assert np.array_equal(strain_colors(np.array([0.5])), STRAIN_LUT[[128]])


def test_greedy_colouring_separates_every_edge():
    rng = np.random.default_rng(0)
    pts = rng.random((300, 2))
    from scipy.spatial import Delaunay
    tri = Delaunay(pts).simplices                       # a planar graph
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [0, 2]]])
    col = color_graph(300, edges, preferred=rng.integers(0, 100, 300))
    assert (col[edges[:, 0]] != col[edges[:, 1]]).all()
    assert col.max() < len(FRAGMENT_COLORS)              # a planar graph needs few colours


def test_colouring_keeps_preferred_colours_when_free_and_grows_when_needed():
    col = color_graph(3, np.array([[0, 1]]), preferred=np.array([4, 4, 9]))
    assert col[0] == 4 and col[1] != 4 and col[2] == 9
    n = 20                                              # a complete graph needs n colours
    i, j = np.triu_indices(n, 1)
    col = color_graph(n, np.stack([i, j], 1))
    assert len(set(col.tolist())) == n
    pal = fragment_palette(int(col.max()) + 1)
    assert len({tuple(c) for c in pal}) == len(pal)
