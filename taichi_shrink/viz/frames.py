"""Frames of the layer in the styles of the paper's figures (MODEL.md §8).

:class:`FrameRenderer` turns a state (numpy arrays) into an RGB image with the
:class:`~taichi_shrink.viz.raster.Rasterizer`. The sample [0, L]^2 fills a square image of
``width`` x ``width`` pixels, y up (row 0 is the top of the sample, y = L).

Modes:

``strain`` (Fig. 4)
    polygons filled blue; every intact beam a line from centroid to centroid coloured by
    its strain ratio eps_b / eps_th (:func:`~taichi_shrink.viz.palette.strain_colors`);
    broken beams are not drawn, so cracks show as gaps in the network.
``cracks`` (Fig. 1c)
    the shared edges of broken beams as dark lines on a light layer.
``fragments`` (Fig. 6)
    each fragment (connected cluster of free polygons linked by intact beams, MODEL §7)
    filled with its own colour, different from its neighbours'; the fixed boundary
    polygons (the wall) neutral grey; cracks dark.
``lattice`` (Fig. 1a, b)
    the polygons with their outlines, boundary polygons red, the (intact) beam network.

Polygons are drawn where the state puts them: each vertex rotated by the polygon's
rotation about its centroid and translated by its displacement. Crack lines lie midway
between the two polygons' copies of their shared edge. Every frame carries a label with
the strain and the broken fraction; a still can carry a colour bar of the strain palette.
"""

from __future__ import annotations

import functools
import logging
import math
import os

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import ParameterError
from ..lattice import Lattice
from .palette import COLORS, STRAIN_LUT, color_graph, fragment_palette, strain_colors, strain_ratio
from .raster import Rasterizer, pack_rgb
from .yuv import update_region

__all__ = ["FrameRenderer", "MODES", "default_width", "check_width", "check_mode",
           "fragment_labels", "draw_text", "text_bitmap"]

log = logging.getLogger(__name__)

#: the rendering modes
MODES: tuple[str, ...] = ("strain", "cracks", "fragments", "lattice")

#: line widths [cm] (each at least the minimum [pixels] next to it)
_WIDTH = {"beam": (0.16, 1.5), "crack": (0.16, 1.5), "crack_fragments": (0.10, 1.0),
          "outline": (0.05, 1.0), "network": (0.08, 1.0)}
_MIN_WIDTH, _MAX_WIDTH = 64, 16384


def default_width(L: int) -> int:
    """Default image width [pixels]: about 10 pixels per lattice unit, rounded up to a
    multiple of 256 (1024 for L = 80; at least 256)."""
    return max(256, 256 * math.ceil(10 * int(L) / 256))


def check_width(width: int | None, L: int) -> int:
    """The image width to use: ``width`` checked (an even integer in [64, 16384] pixels,
    even for the H.264 codec), or :func:`default_width` when None."""
    if width is None:
        return default_width(L)
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)) \
            or not (_MIN_WIDTH <= width <= _MAX_WIDTH) or width % 2:
        raise ParameterError(f"parameter 'width' = {width!r} is not allowed; give an even number of "
                             f"pixels between {_MIN_WIDTH} and {_MAX_WIDTH}")
    return int(width)


def check_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`MODES`, else a ParameterError naming them."""
    if mode not in MODES:
        raise ParameterError(f"parameter 'mode' = {mode!r} is not allowed; choose one of {', '.join(MODES)}")
    return mode


def fragment_labels(lattice: Lattice, broken: np.ndarray) -> tuple[np.ndarray, int]:
    """Fragments (MODEL §7): connected clusters of free polygons linked by intact beams.

    Returns ``(labels, n)``: labels (N,) int, 0..n-1 for free polygons numbered by their
    lowest polygon id, -1 for the boundary polygons (the wall, not a fragment).
    """
    free = ~np.asarray(lattice.polygon_boundary, dtype=bool)
    bi, bj = lattice.beam_i, lattice.beam_j
    link = ~np.asarray(broken, dtype=bool) & free[bi] & free[bj]
    n_poly = lattice.n_polygons
    graph = coo_matrix((np.ones(int(link.sum()), dtype=np.int8), (bi[link], bj[link])),
                       shape=(n_poly, n_poly))
    _, comp = connected_components(graph, directed=False)
    # number the components of free polygons in the order of their lowest polygon id
    free_ids = np.flatnonzero(free)
    _, first, inverse = np.unique(comp[free_ids], return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    labels = np.full(n_poly, -1, dtype=np.int64)
    labels[free_ids] = rank[inverse]
    return labels, len(first)


# ------------------------------------------------------------------------ text
@functools.lru_cache(maxsize=1)
def _font():
    import matplotlib
    from matplotlib.ft2font import FT2Font
    return FT2Font(os.path.join(matplotlib.get_data_path(), "fonts", "ttf", "DejaVuSans.ttf"))


@functools.lru_cache(maxsize=512)
def _run_bitmap(text: str, size: int) -> tuple[np.ndarray, float, float, float]:
    """One run of text laid out by FreeType (through matplotlib, no figure): its
    anti-aliased coverage (h, w) uint8, the pen position of its column 0 and the height of
    its row 0 above the baseline, and its advance [pixels]."""
    font = _font()
    font.set_size(float(size), 72.0)
    font.set_text(text, 0.0)
    font.draw_glyphs_to_bitmap(antialiased=True)
    img = np.asarray(font.get_image(), dtype=np.uint8).copy()
    img.flags.writeable = False
    w, h = font.get_width_height()                 # 26.6 fixed point, like the offsets
    return img, font.get_bitmap_offset()[0] / 64.0, (h - font.get_descent()) / 64.0 + 1.0, w / 64.0


def _runs(text: str) -> list[str]:
    """``text`` cut into runs: each digit alone, the characters between digits together
    (a label's numbers change from frame to frame, its words do not)."""
    runs: list[str] = []
    for ch in text:
        if ch.isdigit() or not runs or runs[-1][-1].isdigit():
            runs.append(ch)
        else:
            runs[-1] += ch
    return runs


@functools.lru_cache(maxsize=512)
def text_bitmap(text: str, size: int) -> tuple[np.ndarray, int]:
    """Anti-aliased coverage (h, w) uint8 of ``text`` in DejaVu Sans at ``size`` pixels and
    the baseline's row in it.

    The text is composed from runs (:func:`_runs`) that FreeType lays out and renders once
    each (cached), placed one after the other by their advances, on a common baseline:
    a movie's label, whose digits change at every frame, then costs a few small copies
    instead of a layout and rendering of the whole string (~0.9 ms per frame). Digits of
    DejaVu Sans share one advance, so numbers do not jitter from frame to frame.
    """
    if not text:
        return np.zeros((1, 0), dtype=np.uint8), 0
    pieces, pen, first = [], 0.0, None
    for run in _runs(text):
        img, left, top, advance = _run_bitmap(run, size)
        first = left if first is None else first
        pieces.append((img, int(round(pen + left - first)), top))
        pen += advance
    base = int(math.ceil(max(top for _, _, top in pieces)))
    rows = [(base - int(round(top)), img) for img, _, top in pieces]
    h = max(y + img.shape[0] for y, img in rows)
    w = max(x + img.shape[1] for img, x, _ in pieces)
    out = np.zeros((h, w), dtype=np.uint8)
    for (y, img), (_, x, _) in zip(rows, pieces):
        np.maximum(out[y:y + img.shape[0], x:x + img.shape[1]], img,
                   out=out[y:y + img.shape[0], x:x + img.shape[1]])
    out.flags.writeable = False
    return out, base


def draw_text(img: np.ndarray, x: int, baseline: int, text: str, size: int,
              color: tuple[int, int, int] = COLORS["label"]) -> int:
    """Blend ``text`` into ``img`` (H, W, 3) uint8 with its baseline at row ``baseline``,
    starting at column ``x`` [pixels]; returns the column after it. Clipped to the image."""
    if not text:
        return x
    alpha, base = text_bitmap(text, size)
    top = baseline - base
    h, w = alpha.shape
    y0, y1 = max(top, 0), min(top + h, img.shape[0])
    x0, x1 = max(x, 0), min(x + w, img.shape[1])
    if y0 < y1 and x0 < x1:
        a = alpha[y0 - top:y1 - top, x0 - x:x1 - x, None].astype(np.uint16)
        region = img[y0:y1, x0:x1].astype(np.uint16)
        col = np.asarray(color, dtype=np.uint16)
        img[y0:y1, x0:x1] = ((region * (255 - a) + col * a + 127) // 255).astype(np.uint8)
    return x + w


def _draw_box(img: np.ndarray, y0: int, y1: int, x0: int, x1: int, opacity: float = 0.75) -> None:
    """Lighten a rectangle towards white (the label's background)."""
    region = img[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] = np.rint(region + (255.0 - region) * opacity).astype(np.uint8)


# ---------------------------------------------------------------------- frames
class FrameRenderer:
    """Renders states of one layer into RGB frames (see the module docstring).

    Parameters
    ----------
    lattice : the layer (:class:`~taichi_shrink.lattice.Lattice`)
    eps_th : (B,) or scalar, breaking strain of each beam (the palette's r = 1)
    width : image width = height [pixels], even; default :func:`default_width`

    Taichi must be initialised (:func:`taichi_shrink.init`); the rasterizer's fields are
    allocated here, once.
    """

    def __init__(self, lattice: Lattice, eps_th: np.ndarray | float, width: int | None = None) -> None:
        self.lattice = lattice
        self.L = int(lattice.L)
        self.width = self.height = check_width(width, self.L)
        #: pixels per cm
        self.scale = self.width / self.L
        n, b = lattice.n_polygons, lattice.n_beams
        eps = np.broadcast_to(np.asarray(eps_th, dtype=np.float64), (b,))
        if not np.all(np.isfinite(eps)) or np.any(eps <= 0):
            raise ParameterError("parameter 'eps_th' must be positive and finite for every beam")
        self.eps_th = np.array(eps)
        offset = np.asarray(lattice.polygon_vert_offset, dtype=np.int64)
        counts = np.diff(offset)
        #: (V,) polygon of each vertex
        self._vert_polygon = np.repeat(np.arange(n), counts)
        #: (V,) the vertex after each vertex of the same polygon
        self._vert_next = np.arange(1, len(lattice.polygon_verts) + 1)
        self._vert_next[offset[1:] - 1] = offset[:-1]
        self._verts = np.asarray(lattice.polygon_verts, dtype=np.float64)
        self._vert_rel = self._verts - lattice.polygon_centroid[self._vert_polygon]
        edge = np.asarray(lattice.beam_edge, dtype=np.float64)
        self._edge_rel_i = edge - lattice.polygon_centroid[lattice.beam_i][:, None, :]
        self._edge_rel_j = edge - lattice.polygon_centroid[lattice.beam_j][:, None, :]
        self._boundary = np.asarray(lattice.polygon_boundary, dtype=bool)
        # polygon edges on the sample's perimeter (edge k -> next): with the shared edges
        # of the beams they are every outline, each drawn once
        v, w = self._verts, self._verts[self._vert_next]
        side = [(v[:, a] == x) & (w[:, a] == x) for a in (0, 1) for x in (0.0, float(self.L))]
        self._perimeter = np.flatnonzero(np.logical_or.reduce(side))
        self._all_beams = np.arange(b)
        # segment templates whose end points move with the polygons (Rasterizer.set_anchors):
        # [0, B) beams centroid to centroid, [B, 2B) the beams' shared edges (end points
        # midway between the two polygons), [2B, 2B + P) the polygon edges on the perimeter
        bi, bj = lattice.beam_i.astype(np.int64), lattice.beam_j.astype(np.int64)
        c_px = self.to_pixels(lattice.polygon_centroid)
        k = self._perimeter
        per_poly = self._vert_polygon[k]
        ends = np.concatenate([
            np.concatenate([c_px[bi], c_px[bj]], axis=1),
            np.concatenate([self.to_pixels(edge[:, 0]), self.to_pixels(edge[:, 1])], axis=1),
            np.concatenate([self.to_pixels(self._verts[k]), self.to_pixels(self._verts[self._vert_next[k]])], axis=1)])
        anchors = np.concatenate([np.stack([bi, bi, bj, bj], axis=1), np.stack([bi, bj, bi, bj], axis=1),
                                  np.stack([per_poly] * 4, axis=1)])
        self._templates = {"beam": 0, "edge": b, "perimeter": 2 * b}
        self.raster = Rasterizer(self.width, self.height, offset, len(ends), max_anchored=len(ends))
        self.raster.set_polygon_shapes(self.to_pixels(self._verts), c_px)
        self.raster.set_anchors(ends, anchors)
        self._colorbar_cache: dict[int, np.ndarray] = {}
        self._poly_cache: dict[tuple[str, str], np.ndarray] = {}

    # ------------------------------------------------------------- geometry
    # The rasterizer moves polygons and segments in its kernels (Rasterizer.move_polygons,
    # set_anchored_segments); these numpy versions of the same geometry (in cm) are the
    # reference the tests hold the kernels to, and serve callers that want coordinates.
    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) sample coordinates [cm] -> pixel coordinates (x right, y down) [pixels]."""
        xy = np.asarray(xy, dtype=np.float64)
        out = np.empty(xy.shape, dtype=np.float64)
        np.multiply(xy[..., 0], self.scale, out=out[..., 0])
        np.multiply(self.L - xy[..., 1], self.scale, out=out[..., 1])
        return out

    @staticmethod
    def _trig(rotation: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """(cos(phi) - 1, sin(phi)) per polygon, the first as -2 sin^2(phi/2): exactly zero
        for phi = 0, so an unmoved polygon is drawn at its exact vertices."""
        if rotation is None:
            return None
        return -2.0 * np.sin(0.5 * rotation) ** 2, np.sin(rotation)

    @staticmethod
    def _turn(rel: np.ndarray, cm1: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(R(phi) - I) rel for points rel (..., 2) with cm1, s broadcast against rel[..., 0]."""
        rx, ry = rel[..., 0], rel[..., 1]
        out = np.empty(rel.shape, dtype=np.float64)
        out[..., 0] = cm1 * rx - s * ry
        out[..., 1] = s * rx + cm1 * ry
        return out

    def moved_vertices(self, displacement: np.ndarray | None, rotation: np.ndarray | None) -> np.ndarray:
        """(V, 2) polygon vertices [cm] rotated by ``rotation`` [rad] about their centroid and
        translated by ``displacement`` [cm] (each None: zero)."""
        v = self._verts
        if displacement is None and rotation is None:
            return v
        v = v.copy()
        if displacement is not None:
            v += displacement[self._vert_polygon]
        if rotation is not None:
            cm1, s = self._trig(rotation)
            vp = self._vert_polygon
            v += self._turn(self._vert_rel, cm1[vp], s[vp])
        return v

    def moved_centroids(self, displacement: np.ndarray | None) -> np.ndarray:
        """(N, 2) centroids r_i^0 + u_i [cm]."""
        c = self.lattice.polygon_centroid
        return c if displacement is None else c + displacement

    def crack_edges(self, beams: np.ndarray, displacement: np.ndarray | None,
                    rotation: np.ndarray | None) -> np.ndarray:
        """(k, 2, 2) shared edges [cm] of ``beams``, each end point midway between its copy
        moved with polygon i and its copy moved with polygon j."""
        lat = self.lattice
        e = lat.beam_edge[beams]
        if displacement is None and rotation is None:
            return e
        bi, bj = lat.beam_i[beams], lat.beam_j[beams]
        moved = e.copy()
        if displacement is not None:
            moved += (0.5 * (displacement[bi] + displacement[bj]))[:, None, :]
        if rotation is not None:
            cm1, s = self._trig(rotation)
            moved += 0.5 * self._turn(self._edge_rel_i[beams], cm1[bi][:, None], s[bi][:, None])
            moved += 0.5 * self._turn(self._edge_rel_j[beams], cm1[bj][:, None], s[bj][:, None])
        return moved

    def _line_width(self, what: str) -> float:
        cm, px = _WIDTH[what]
        return max(px, cm * self.scale)

    # ------------------------------------------------------------ rendering
    def render(self, mode: str, *, displacement: np.ndarray | None = None,
               rotation: np.ndarray | None = None, broken: np.ndarray | None = None,
               beam_strain: np.ndarray | None = None, strain: float = 0.0,
               broken_fraction: float | None = None, colorbar: bool = False,
               yuv: np.ndarray | None = None) -> np.ndarray:
        """One frame, (H, W, 3) uint8 (W + the colour bar's width with ``colorbar``).

        displacement : (N, 2) u_i [cm]; rotation : (N,) phi_i [rad]; broken : (B,) bool;
        beam_strain : (B,) eps_b (needed by mode ``strain``); strain : the imposed strain
        eps (label); broken_fraction : label value, default the fraction of ``broken``;
        colorbar : append the strain palette's colour bar (mode ``strain`` only).
        yuv : a uint8 array of ``yuv420p_size(H, W)`` bytes (:mod:`.yuv`) that also
            receives the frame's yuv420p planes, label included (a movie frame; not with
            ``colorbar``).
        """
        check_mode(mode)
        if colorbar and yuv is not None:
            raise ParameterError("a frame with a colour bar has no yuv420p planes: pass colorbar or yuv")
        n, b = self.lattice.n_polygons, self.lattice.n_beams
        u = _optional_array("displacement", displacement, (n, 2), np.float64)
        phi = _optional_array("rotation", rotation, (n,), np.float64)
        brk = _optional_array("broken", broken, (b,), bool)
        brk = np.zeros(b, dtype=bool) if brk is None else brk
        eb = _optional_array("beam_strain", beam_strain, (b,), np.float64)
        if mode == "strain" and eb is None:
            raise ParameterError("mode 'strain' needs 'beam_strain' ((B,) longitudinal beam strains)")
        if broken_fraction is None:
            broken_fraction = float(brk.mean()) if b else 0.0

        pose = _Pose(u, phi, brk, eb)
        # a mode gives packed polygon colours (N,), segment groups (template ids, width,
        # packed colour(s)) drawn in order (later groups win ties), and the background
        polygon_colors, segments, background = getattr(self, f"_mode_{mode}")(pose)
        # the rasterizer moves polygons and segments itself (pixel y is down: angles flip)
        offset = np.zeros((n, 2)) if u is None else np.stack([u[:, 0], -u[:, 1]], axis=1) * self.scale
        self.raster.move_polygons(offset, np.zeros(n) if phi is None else -phi, polygon_colors)
        if len(segments) == 1:
            ids, widths, colors = segments[0]
        elif segments:
            ids = np.concatenate([s[0] for s in segments])
            widths = np.concatenate([np.full(len(s[0]), s[1], dtype=np.float32) for s in segments])
            colors = np.concatenate([np.broadcast_to(s[2], (len(s[0]),)) for s in segments])
        else:
            ids, widths, colors = np.zeros(0, dtype=np.int32), 1.0, 0
        self.raster.set_anchored_segments(ids, widths, colors)
        img = self.raster.render(_PACKED[background], yuv=yuv)
        box = self._label(img, f"ε = {strain:.5f}   broken {100.0 * broken_fraction:.2f} %")
        if yuv is not None:
            update_region(img, yuv, *box)
        if colorbar:
            if mode == "strain":
                img = np.concatenate([img, self.colorbar(self.height)], axis=1)
            else:
                log.warning("colour bar requested for mode %r: only mode 'strain' has a palette; "
                            "drawn without it", mode)
        return img

    def _segments_px(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(k, 4) pixel end points of segments from sample points a, b (k, 2) [cm]."""
        out = np.empty((len(a), 4), dtype=np.float64)
        out[:, :2] = self.to_pixels(a)
        out[:, 2:] = self.to_pixels(b)
        return out

    def _ids(self, kind: str, index: np.ndarray) -> np.ndarray:
        """Anchored template ids of ``kind`` (beam, edge, perimeter) number ``index``."""
        return (self._templates[kind] + np.asarray(index)).astype(np.int32)

    def _polygon_colors(self, free: str, wall: str) -> np.ndarray:
        """(N,) packed colours: ``free`` for free polygons, ``wall`` for boundary ones (cached)."""
        key = (free, wall)
        if key not in self._poly_cache:
            self._poly_cache[key] = np.where(self._boundary, _PACKED[wall], _PACKED[free]).astype(np.int32)
        return self._poly_cache[key]

    def _mode_strain(self, pose):
        intact = np.flatnonzero(~pose.broken)
        ratio = strain_ratio(pose.beam_strain[intact], self.eps_th[intact])
        colors = _STRAIN_LUT_PACKED[np.rint(ratio * 255.0).astype(np.intp)]
        seg = (self._ids("beam", intact), self._line_width("beam"), colors)
        return self._polygon_colors("polygon_blue", "polygon_blue"), [seg], "background"

    def _mode_cracks(self, pose):
        cracks = (self._ids("edge", np.flatnonzero(pose.broken)), self._line_width("crack"),
                  _PACKED["crack"])
        return self._polygon_colors("layer", "wall_light"), [cracks], "background"

    def fragment_colors(self, broken: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 fill colour of every polygon in mode ``fragments``: its fragment's
        colour (different from every neighbouring fragment's) or the wall grey."""
        lat = self.lattice
        labels, n_frag = fragment_labels(lat, broken)
        free = labels >= 0
        li, lj = labels[lat.beam_i], labels[lat.beam_j]
        touch = (li >= 0) & (lj >= 0) & (li != lj)
        edges = np.unique(np.sort(np.stack([li[touch], lj[touch]], axis=1), axis=1), axis=0)
        size = np.bincount(labels[free], minlength=n_frag)
        lowest = np.full(n_frag, lat.n_polygons, dtype=np.int64)
        np.minimum.at(lowest, labels[free], np.flatnonzero(free))
        # big fragments first; a fragment prefers a colour derived from its lowest polygon
        # id, so colours stay put from frame to frame as fragments split off
        order = np.lexsort((lowest, -size))
        preferred = ((lowest * 2654435761) % (1 << 32)) >> 16
        colour = color_graph(n_frag, edges, order=order, preferred=preferred)
        pal = fragment_palette(int(colour.max()) + 1 if n_frag else 1)
        out = np.empty((lat.n_polygons, 3), dtype=np.uint8)
        out[:] = COLORS["wall"]
        out[free] = pal[colour[labels[free]]]
        return out

    def _mode_fragments(self, pose):
        cracks = (self._ids("edge", np.flatnonzero(pose.broken)),
                  self._line_width("crack_fragments"), _PACKED["crack"])
        return pack_rgb(self.fragment_colors(pose.broken)), [cracks], "background"

    def _mode_lattice(self, pose):
        outline = (np.concatenate([self._ids("edge", self._all_beams),
                                   self._ids("perimeter", np.arange(len(self._perimeter)))]),
                   self._line_width("outline"), _PACKED["outline"])
        network = (self._ids("beam", np.flatnonzero(~pose.broken)), self._line_width("network"),
                   _PACKED["beam"])
        return self._polygon_colors("free", "boundary_red"), [outline, network], "background"

    def close(self) -> None:
        """Free the rasterizer's fields (the renderer cannot be used afterwards)."""
        self.raster.destroy()

    # ------------------------------------------------------------- overlays
    @property
    def font_size(self) -> int:
        """Label text height [pixels]."""
        return max(10, round(self.width / 56))

    def _label(self, img: np.ndarray, text: str) -> tuple[int, int, int, int]:
        """Draw ``text`` in a box at the top left; returns the box (y0, y1, x0, x1) [pixels]."""
        size = self.font_size
        alpha, base = text_bitmap(text, size)
        pad = max(2, size // 3)
        h, w = alpha.shape
        y1, x1 = min(img.shape[0], h + 3 * pad), min(img.shape[1], w + 3 * pad)
        _draw_box(img, pad // 2, y1, pad // 2, x1)
        draw_text(img, pad + pad // 2, pad + pad // 2 + base, text, size)
        return pad // 2, y1, pad // 2, x1

    def colorbar(self, height: int) -> np.ndarray:
        """(height, w, 3) uint8 strip: the strain palette from r = 0 (bottom) to 1 (top), with
        ticks and the title eps_b / eps_th; w even."""
        if height in self._colorbar_cache:
            return self._colorbar_cache[height]
        size = max(10, round(height / 56))
        w = 2 * math.ceil(max(5.5 * size, 0.1 * height) / 2)
        strip = np.full((height, w, 3), 255, dtype=np.uint8)
        top, bottom = int(3.2 * size), height - int(1.5 * size)
        x0, x1 = int(0.2 * w), int(0.2 * w) + max(6, int(1.2 * size))
        rows = np.arange(top, bottom)
        r = 1.0 - (rows - top) / max(1, bottom - top - 1)
        strip[top:bottom, x0:x1] = strain_colors(r)[:, None, :]
        strip[top - 1, x0 - 1:x1 + 1] = strip[bottom, x0 - 1:x1 + 1] = 0
        strip[top - 1:bottom + 1, x0 - 1] = strip[top - 1:bottom + 1, x1] = 0
        for value in (0.0, 0.25, 0.5, 0.75, 1.0):
            y = int(round(top + (1.0 - value) * (bottom - top - 1)))
            strip[y, x1:x1 + max(3, size // 3)] = 0
            draw_text(strip, x1 + max(4, size // 2), y + size // 3, f"{value:g}", int(0.8 * size))
        x = draw_text(strip, x0 - size // 4, int(1.6 * size), "ε", size)
        x = draw_text(strip, x, int(1.6 * size) + size // 3, "b", int(0.7 * size))
        x = draw_text(strip, x, int(1.6 * size), " / ε", size)
        draw_text(strip, x, int(1.6 * size) + size // 3, "th", int(0.7 * size))
        strip.flags.writeable = False
        self._colorbar_cache[height] = strip
        return strip


#: the named colours packed 0xRRGGBB, and the strain palette's lookup table packed
_PACKED: dict[str, int] = {k: int(pack_rgb(np.array(v))) for k, v in COLORS.items()}
_STRAIN_LUT_PACKED: np.ndarray = pack_rgb(STRAIN_LUT)


class _Pose:
    """The state of one frame as the modes need it."""

    def __init__(self, u, phi, broken, beam_strain):
        self.u, self.phi = u, phi
        self.broken, self.beam_strain = broken, beam_strain


def _optional_array(name: str, value, shape: tuple[int, ...], dtype) -> np.ndarray | None:
    if value is None:
        return None
    a = np.asarray(value)
    if a.shape != shape:
        raise ParameterError(f"{name!r} has shape {a.shape}; expected {shape}")
    a = a.astype(dtype, copy=False)
    if dtype is not bool and not np.all(np.isfinite(a)) and name != "beam_strain":
        raise ParameterError(f"{name!r} holds non-finite values")
    return a

