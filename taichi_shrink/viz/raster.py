"""A small off-screen rasterizer in Taichi kernels: convex polygons and anti-aliased lines.

Everything is in **pixel coordinates**: x to the right, y downwards; pixel (row y, column x)
covers [x, x+1) x [y, y+1) and is sampled at its centre (x + 0.5, y + 0.5).

Inputs, each copied into fields allocated once at construction:

- polygons: fixed topology (CSR vertex offsets); per frame either vertex positions
  (:meth:`Rasterizer.set_polygons`) or rigid poses of polygons whose rest shapes were given
  once (:meth:`~Rasterizer.set_polygon_shapes`, :meth:`~Rasterizer.move_polygons`: the
  kernel rotates and shifts the vertices), and a colour per polygon;
- segments: per frame either end points (:meth:`~Rasterizer.set_segments`) or a selection
  of templates anchored to polygons, placed by the kernel from the polygons' poses
  (:meth:`~Rasterizer.set_anchors`, :meth:`~Rasterizer.set_anchored_segments`), with a width
  and a colour per segment.

What a frame is made of:

- Polygons mark the pixel centres inside them, grown by :data:`GROW` pixels (scan lines:
  the span between the crossings of the row with the polygon's edges) in the buffer
  ``pixel_polygon`` with their id. Polygons of a layer do not overlap; where displaced or
  grown ones do, the higher id wins.
- A line of width ``w`` with round caps covers a pixel by
  ``cov = clamp(w/2 + 0.5 - d, 0, 1)``, ``d`` the distance from the pixel centre to the
  segment. The coverage, quantised to 8 bits, and the segment id are packed into one
  integer ``cov << 23 | id`` kept in ``pixel_line`` by maximum: where lines overlap, the
  most covering one wins (ties: the higher id).
- The resolve step blends the winning line's colour over the polygon's colour (or the
  background) in integer arithmetic, writes the RGB image and clears both buffers.

Both buffers are merged with a maximum, which does not depend on the order in which
primitives are drawn, so a frame is bit-identical from run to run and from one thread count
to another. Two ways of running the drawing in parallel give the same pixels:

``"bands"`` (default)
    the image is cut into bands of :data:`BAND_ROWS` rows; ``_bin`` lists the primitives
    touching each band (a counting sort) and ``_render_bands`` runs one band per thread
    at a time:
    it draws its primitives' rows of that band with plain loads and stores (no two threads
    touch the same pixel, so no atomics, which cost ~10 ns each on this CPU) and resolves
    the band while it is in the cache.
``"atomic"``
    one thread per primitive, merging with ``atomic_max``, then a separate resolve pass;
    simpler and slower, used when the band lists would overflow their capacity.

The inner loops are branch-free where a branch would be unpredictable (line coverage).
Colours are packed ``0xRRGGBB`` integers (see :func:`pack_rgb`). Every float computed in
the kernels is f32, whatever Taichi's ``default_fp``.
"""

# no "from __future__ import annotations": Taichi reads kernel annotations as objects

import logging

import numpy as np
import taichi as ti

from ..errors import ParameterError
from .yuv import check_planes, chroma, luma, rgb_to_yuv420p

__all__ = ["Rasterizer", "pack_rgb", "unpack_rgb", "MAX_SEGMENTS", "BAND_ROWS", "GROW", "SERIAL_BELOW"]

log = logging.getLogger(__name__)

#: segment ids share an int32 with an 8-bit coverage: at most 2**23 segments
MAX_SEGMENTS = 1 << 23
_ID_MASK = MAX_SEGMENTS - 1
#: pixel rows per band of the band-parallel drawing
BAND_ROWS = 32
#: polygons are grown by this much [pixels] (a pixel centre this close outside still
#: counts as inside), so that adjacent polygons that have drifted a fraction of a pixel
#: apart, or meet at a shared edge, leave no pin holes; only gaps wider than about twice
#: this show as background
GROW = 0.3
#: Taichi's CPU backend hands a parallel range-for to its threads in blocks of at least
#: 512 consecutive iterations (its adaptive block size; ``ti.loop_config(block_dim=...)``
#: does not lower it on the CPU), so a loop over 32 bands would run on one thread. The
#: band loops therefore run over ``n_bands * _SPREAD`` iterations and draw band
#: ``t // _SPREAD`` at ``t % _SPREAD == 0``: one band per block, the other iterations idle
#: (~1 ns each). Which thread draws which band never changes a pixel.
_SPREAD = 512
#: below this many vertices + segments, the per-frame preparation kernels (moving the
#: polygons, their edges, placing the segments, binning) run their loops on one thread:
#: each parallel loop costs a launch of the thread pool (~0.1 ms here, more when its
#: threads have gone to sleep, as they have between the simulation's chunks of steps),
#: more than the loop's own work at these sizes (an L = 80 layer: ~80,000)
SERIAL_BELOW = 200_000


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) colours with channels 0..255 -> (...) int32 ``0xRRGGBB``."""
    c = np.asarray(rgb)
    if c.shape[-1:] != (3,):
        raise ParameterError(f"colours must have shape (..., 3); got {c.shape}")
    if c.dtype != np.uint8:
        c = np.clip(np.rint(c), 0, 255)
    c = c.astype(np.int32)
    return (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(...) ``0xRRGGBB`` integers -> (..., 3) uint8."""
    p = np.asarray(packed, dtype=np.int64)
    return np.stack([(p >> 16) & 255, (p >> 8) & 255, p & 255], axis=-1).astype(np.uint8)


@ti.func
def _blend(base, top, cov):
    """round((base * (255 - cov) + top * cov) / 255) of the low bytes of base and top;
    (v + 1 + (v >> 8)) >> 8 equals v // 255 for every v this sum can take (checked
    exhaustively), and is cheaper than a division."""
    v = (base & 255) * (255 - cov) + (top & 255) * cov + 127
    return (v + 1 + (v >> 8)) >> 8


@ti.data_oriented
class Rasterizer:
    """Draws filled convex polygons and anti-aliased line segments into an RGB image.

    The polygon topology (CSR vertex offsets) is fixed at construction; vertex positions,
    colours and the segment list change per frame. Every field is allocated here, once,
    at its final size.

    Parameters
    ----------
    width, height : image size [pixels]
    polygon_vert_offset : (N+1,) int, CSR offsets of each polygon's vertices (convex
        polygons, either orientation, at least 3 vertices each)
    max_segments : capacity of the segment list (lines per frame)
    method : ``"bands"`` or ``"atomic"`` (module docstring); same pixels either way
    max_anchored : capacity of the anchored segment templates (:meth:`set_anchors`)
    """

    METHODS = ("bands", "atomic")

    def __init__(self, width: int, height: int, polygon_vert_offset: np.ndarray,
                 max_segments: int, method: str = "bands", max_anchored: int = 0) -> None:
        offset = np.asarray(polygon_vert_offset, dtype=np.int64)
        if offset.ndim != 1 or len(offset) < 1 or offset[0] != 0 or np.any(np.diff(offset) < 3):
            raise ParameterError("polygon_vert_offset must be CSR offsets starting at 0 with >= 3 "
                                 "vertices per polygon")
        if not (0 <= max_segments < MAX_SEGMENTS):
            raise ParameterError(f"parameter 'max_segments' = {max_segments} is out of range; "
                                 f"allowed: 0 <= max_segments < {MAX_SEGMENTS}")
        if max_anchored < 0:
            raise ParameterError(f"parameter 'max_anchored' = {max_anchored} must be >= 0")
        if width < 1 or height < 1:
            raise ParameterError(f"image size {width} x {height} pixels must be positive")
        self.width, self.height = int(width), int(height)
        self.n_polygons = len(offset) - 1
        self.n_verts = int(offset[-1])
        self.max_segments = int(max_segments)
        self.max_anchored = int(max_anchored)
        self.n_segments = 0
        self.method = method
        self.n_bands = -(-self.height // BAND_ROWS)
        #: capacity of the band lists: ~3 bands per primitive (one primitive spans
        #: 1 + its height / BAND_ROWS bands); beyond it a frame is drawn with "atomic"
        self.band_capacity = 3 * (self.n_polygons + self.max_segments) + self.n_bands
        #: the preparation kernels' loops run serially (see SERIAL_BELOW)
        self.serial_prep = self.n_verts + self.max_segments < SERIAL_BELOW

        fb = ti.FieldsBuilder()
        #: (N+1,) i32, CSR offsets into the vertex arrays
        self.polygon_offset = ti.field(ti.i32)
        #: (V,) i32, index of the next vertex of the same polygon (its edge runs k -> next)
        self.vert_next = ti.field(ti.i32)
        #: (V,) vec2 f32, vertex positions [pixels]
        self.vert_pos = ti.Vector.field(2, ti.f32)
        #: (V,) i32, polygon of each vertex
        self.vert_polygon = ti.field(ti.i32)
        #: (V,) vec2 f32, rest position of each vertex [pixels] (set_polygon_shapes)
        self.vert_home = ti.Vector.field(2, ti.f32)
        #: (N,) vec2 f32, each polygon's centre of rotation at rest [pixels]
        self.polygon_centre = ti.Vector.field(2, ti.f32)
        #: (N,) vec4 f32, the pose of move_polygons: (offset x, offset y [pixels],
        #: cos(angle) - 1, sin(angle))
        self.polygon_pose = ti.Vector.field(4, ti.f32)
        #: (T,) vec4 f32, anchored segment templates: rest end points (x0, y0, x1, y1) [pixels]
        self.anchored_ends = ti.Vector.field(4, ti.f32)
        #: (T,) vec4 i32, the two polygons each end point moves with (a0, b0, a1, b1): an
        #: end point goes midway between its copies moved with polygon a and with polygon b
        self.anchored_polygons = ti.Vector.field(4, ti.i32)
        #: (V,) vec4 f32, edge k -> next with end points ordered by (y, x): (ya, yb, xa, xb) [pixels]
        self.edge_ends = ti.Vector.field(4, ti.f32)
        #: (V,) f32, dx/dy of that edge (0 for a horizontal one)
        self.edge_dxdy = ti.field(ti.f32)
        #: (N,) vec2 f32, (ymin, ymax) of each polygon [pixels]
        self.polygon_yrange = ti.Vector.field(2, ti.f32)
        #: (N,) vec2 i32, its top and bottom vertex (the ends of its two scan-line chains)
        self.polygon_ends = ti.Vector.field(2, ti.i32)
        #: (N,) i32, fill colour 0xRRGGBB
        self.polygon_color = ti.field(ti.i32)
        #: (S,) vec4 f32, segment end points (x0, y0, x1, y1) [pixels]
        self.segment_ends = ti.Vector.field(4, ti.f32)
        #: (S,) f32, coverage radius w/2 + 0.5 of the line [pixels]
        self.segment_radius = ti.field(ti.f32)
        #: (S,) i32, line colour 0xRRGGBB
        self.segment_color = ti.field(ti.i32)
        #: (n_bands,) i32, primitives touching each band; (n_bands+1,) their CSR offsets
        self.band_count = ti.field(ti.i32)
        self.band_offset = ti.field(ti.i32)
        #: (band_capacity,) i32, the band lists: polygon p as p, segment s as N + s
        self.band_items = ti.field(ti.i32)
        #: () i32, total length of the band lists this frame
        self.band_total = ti.field(ti.i32)
        #: (H, W) i32, id of the polygon covering the pixel centre, -1: none
        self.pixel_polygon = ti.field(ti.i32)
        #: (H, W) i32, packed (coverage << 23 | segment id) of the winning line, -1: none
        self.pixel_line = ti.field(ti.i32)
        #: (H, W) vec3 u8, the RGB image drawn by :meth:`draw`, row 0 at the top
        self.image = ti.Vector.field(3, ti.u8)
        nv, npoly, nseg = max(self.n_verts, 1), max(self.n_polygons, 1), max(self.max_segments, 1)
        fb.dense(ti.i, self.n_polygons + 1).place(self.polygon_offset)
        fb.dense(ti.i, nv).place(self.vert_next)
        fb.dense(ti.i, nv).place(self.vert_pos)
        fb.dense(ti.i, nv).place(self.vert_polygon)
        fb.dense(ti.i, nv).place(self.vert_home)
        fb.dense(ti.i, npoly).place(self.polygon_centre, self.polygon_pose)
        fb.dense(ti.i, max(self.max_anchored, 1)).place(self.anchored_ends, self.anchored_polygons)
        fb.dense(ti.i, nv).place(self.edge_ends, self.edge_dxdy)
        fb.dense(ti.i, npoly).place(self.polygon_yrange, self.polygon_ends, self.polygon_color)
        fb.dense(ti.i, nseg).place(self.segment_ends, self.segment_radius, self.segment_color)
        fb.dense(ti.i, self.n_bands).place(self.band_count)
        fb.dense(ti.i, self.n_bands + 1).place(self.band_offset)
        fb.dense(ti.i, self.band_capacity).place(self.band_items)
        fb.place(self.band_total)
        fb.dense(ti.ij, (self.height, self.width)).place(self.pixel_polygon)
        fb.dense(ti.ij, (self.height, self.width)).place(self.pixel_line)
        fb.dense(ti.ij, (self.height, self.width)).place(self.image)
        self._tree = fb.finalize()

        nxt = np.arange(1, self.n_verts + 1, dtype=np.int32)
        nxt[offset[1:] - 1] = offset[:-1]
        self.polygon_offset.from_numpy(offset.astype(np.int32))
        if self.n_verts:
            self.vert_next.from_numpy(nxt)
            self.vert_polygon.from_numpy(np.repeat(np.arange(self.n_polygons, dtype=np.int32),
                                                   np.diff(offset)))
        self._has_shapes = False
        self.pixel_polygon.fill(-1)
        self.pixel_line.fill(-1)
        self._draw_polygons = False

    @property
    def method(self) -> str:
        """``"bands"`` or ``"atomic"``: how the drawing runs in parallel (same pixels)."""
        return self._method

    @method.setter
    def method(self, value: str) -> None:
        if value not in self.METHODS:
            raise ParameterError(f"parameter 'method' = {value!r} is not allowed; choose one of "
                                 f"{', '.join(self.METHODS)}")
        self._method = value

    # ------------------------------------------------------------------ inputs
    def set_polygons(self, verts: np.ndarray, colors: np.ndarray) -> None:
        """Vertex positions (V, 2) [pixels] and fill colours (N,) ``0xRRGGBB`` of all polygons."""
        v = np.ascontiguousarray(verts, dtype=np.float32)
        c = np.ascontiguousarray(colors, dtype=np.int32)
        if v.shape != (self.n_verts, 2) or c.shape != (self.n_polygons,):
            raise ParameterError(f"polygons: expected verts ({self.n_verts}, 2) and colors "
                                 f"({self.n_polygons},); got {v.shape} and {c.shape}")
        if not np.all(np.isfinite(v)):
            raise ParameterError("polygon vertices must be finite")
        self._load_polygons(v)
        self._prepare_polygons(c)
        self._draw_polygons = True

    def set_polygon_shapes(self, home: np.ndarray, centre: np.ndarray) -> None:
        """Rest positions (V, 2) of the vertices and rest centres of rotation (N, 2) of the
        polygons [pixels], for :meth:`move_polygons` and anchored segments."""
        h = np.ascontiguousarray(home, dtype=np.float32)
        c = np.ascontiguousarray(centre, dtype=np.float32)
        if h.shape != (self.n_verts, 2) or c.shape != (self.n_polygons, 2):
            raise ParameterError(f"polygon shapes: expected home ({self.n_verts}, 2) and centre "
                                 f"({self.n_polygons}, 2); got {h.shape} and {c.shape}")
        if self.n_verts:
            self.vert_home.from_numpy(h)
            self.polygon_centre.from_numpy(c)
        self._has_shapes = True

    def move_polygons(self, offset: np.ndarray, angle: np.ndarray, colors: np.ndarray) -> None:
        """Place every polygon rigidly: vertex = home + offset + (R(angle) - I)(home - centre),
        with offset (N, 2) [pixels] and angle (N,) [rad] in pixel coordinates (positive from
        +x towards +y, clockwise on the screen); colors (N,) ``0xRRGGBB``. An unmoved polygon
        (offset 0, angle 0) lands exactly on its rest vertices. Needs set_polygon_shapes."""
        if not self._has_shapes:
            raise ParameterError("move_polygons needs set_polygon_shapes first")
        o = np.ascontiguousarray(offset, dtype=np.float32)
        a = np.ascontiguousarray(angle, dtype=np.float32)
        c = np.ascontiguousarray(colors, dtype=np.int32)
        n = self.n_polygons
        if o.shape != (n, 2) or a.shape != (n,) or c.shape != (n,):
            raise ParameterError(f"move_polygons: expected offset ({n}, 2), angle ({n},), colors ({n},); "
                                 f"got {o.shape}, {a.shape}, {c.shape}")
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(a))):
            raise ParameterError("polygon offsets and angles must be finite")
        self._move_polygons(o, a)
        self._prepare_polygons(c)
        self._draw_polygons = True

    def set_anchors(self, ends: np.ndarray, polygons: np.ndarray) -> None:
        """Templates of segments whose end points move with polygons: rest end points
        (T, 4) = (x0, y0, x1, y1) [pixels] and (T, 4) polygon ids (a0, b0, a1, b1); end point
        k goes midway between its copies moved with polygons a_k and b_k (a_k = b_k: it moves
        with one polygon). Drawn by :meth:`set_anchored_segments`."""
        e = np.ascontiguousarray(ends, dtype=np.float32).reshape(-1, 4)
        p = np.ascontiguousarray(polygons, dtype=np.int32).reshape(-1, 4)
        if len(e) > self.max_anchored or p.shape != e.shape:
            raise ParameterError(f"anchors: expected at most {self.max_anchored} templates of ends (T, 4) "
                                 f"and polygons (T, 4); got {e.shape} and {p.shape}")
        if p.size and (p.min() < 0 or p.max() >= self.n_polygons):
            raise ParameterError(f"anchor polygon ids must lie in 0..{self.n_polygons - 1}")
        if len(e):
            full_e = np.zeros((self.max_anchored, 4), np.float32)
            full_p = np.zeros((self.max_anchored, 4), np.int32)
            full_e[:len(e)], full_p[:len(p)] = e, p
            self.anchored_ends.from_numpy(full_e)
            self.anchored_polygons.from_numpy(full_p)
        self.n_anchored = len(e)

    def set_anchored_segments(self, templates: np.ndarray, width: np.ndarray | float,
                              colors: np.ndarray | int) -> None:
        """The segments of the next frames: anchored templates (n,) placed with the polygons'
        current poses (:meth:`move_polygons`), width (n,) or scalar [pixels], colors."""
        t = np.ascontiguousarray(templates, dtype=np.int32).reshape(-1)
        n = len(t)
        if n > self.max_segments:
            raise ParameterError(f"{n} segments exceed the rasterizer's capacity {self.max_segments}")
        if n and (t.min() < 0 or t.max() >= getattr(self, "n_anchored", 0)):
            raise ParameterError("anchored segment templates out of range (set_anchors first)")
        r = np.ascontiguousarray(np.broadcast_to(np.asarray(width, dtype=np.float32) / 2 + 0.5, (n,)))
        c = np.ascontiguousarray(np.broadcast_to(np.asarray(colors, dtype=np.int32), (n,)))
        if n:
            self._place_anchored(n, t, r, c)
        self.n_segments = n

    def set_segments(self, ends: np.ndarray, width: np.ndarray | float,
                     colors: np.ndarray | int) -> None:
        """Line segments for the next frames.

        ends : (n, 4) end points (x0, y0, x1, y1) [pixels]
        width : (n,) or scalar, line width [pixels]
        colors : (n,) or scalar ``0xRRGGBB``
        """
        e = np.ascontiguousarray(ends, dtype=np.float32).reshape(-1, 4)
        n = len(e)
        if n > self.max_segments:
            raise ParameterError(f"{n} segments exceed the rasterizer's capacity {self.max_segments}")
        if not np.all(np.isfinite(e)):
            raise ParameterError("segment end points must be finite")
        r = np.ascontiguousarray(np.broadcast_to(np.asarray(width, dtype=np.float32) / 2 + 0.5, (n,)))
        c = np.ascontiguousarray(np.broadcast_to(np.asarray(colors, dtype=np.int32), (n,)))
        if n:
            self._load_segments(n, e, r, c)
        self.n_segments = n

    # ----------------------------------------------------------------- drawing
    def render(self, background: int = 0xFFFFFF, out: np.ndarray | None = None,
               yuv: np.ndarray | None = None) -> np.ndarray:
        """Draw the polygons, then the segments, over ``background`` (``0xRRGGBB``).

        Returns the (H, W, 3) uint8 image, written straight into ``out`` when given (a
        C-contiguous uint8 array of that shape), which saves a copy of the image field.
        ``yuv``: a C-contiguous uint8 array of :func:`~taichi_shrink.viz.yuv.yuv420p_size`
        bytes (even H and W) that also receives the image's yuv420p planes, computed while
        each band is resolved (a movie frame's planes, without a pass of its own).
        """
        if out is None:
            out = np.empty((self.height, self.width, 3), dtype=np.uint8)
        elif out.shape != (self.height, self.width, 3) or out.dtype != np.uint8 \
                or not out.flags.c_contiguous:
            raise ParameterError(f"out must be a C-contiguous uint8 array of shape "
                                 f"({self.height}, {self.width}, 3)")
        if yuv is not None:
            check_planes(yuv, self.height, self.width)
        if self._bands():
            if yuv is None:
                self._render_bands(self._n_poly(), out.reshape(-1), int(background))
            else:
                self._render_bands_yuv(self._n_poly(), out.reshape(-1), yuv, int(background))
        else:
            self._rasterize_atomic()
            self._resolve_to(out.reshape(-1), int(background))
            if yuv is not None:
                rgb_to_yuv420p(out, yuv)
        return out

    def draw(self, background: int = 0xFFFFFF) -> None:
        """Like :meth:`render`, leaving the image in the field :attr:`image`."""
        self._rasterize()
        self._resolve_field(int(background))

    def destroy(self) -> None:
        """Free the fields (the object cannot be used afterwards)."""
        self._tree.destroy()

    def _n_poly(self) -> int:
        return self.n_polygons if self._draw_polygons else 0

    def _bands(self) -> bool:
        """Bin the primitives into bands; False when method is "atomic" or the lists overflow."""
        if self._method != "bands":
            return False
        total = self._bin(self._n_poly(), self.n_segments)
        if total > self.band_capacity:
            log.debug("band lists need %d entries > capacity %d: drawing with atomics",
                      total, self.band_capacity)
            return False
        return True

    def _rasterize(self) -> None:
        if self._bands():
            self._raster_bands(self._n_poly())
        else:
            self._rasterize_atomic()

    def _rasterize_atomic(self) -> None:
        if self._n_poly():
            self._fill_polygons_atomic(self._n_poly())
        if self.n_segments:
            self._draw_segments_atomic(self.n_segments)

    # ----------------------------------------------------------------- kernels
    @ti.kernel
    def _load_polygons(self, verts: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        for k in range(self.n_verts):
            self.vert_pos[k] = ti.Vector([verts[k, 0], verts[k, 1]])

    @ti.func
    def _moved(self, point, q):
        """point [pixels] moved with polygon q's pose: point + offset + (R - I)(point - centre)."""
        pose = self.polygon_pose[q]
        rel = point - self.polygon_centre[q]
        return point + ti.Vector([pose[0], pose[1]]) \
            + ti.Vector([pose[2] * rel.x - pose[3] * rel.y, pose[3] * rel.x + pose[2] * rel.y])

    @ti.kernel
    def _move_polygons(self, offset: ti.types.ndarray(dtype=ti.f32, ndim=2),
                       angle: ti.types.ndarray(dtype=ti.f32, ndim=1)):
        ti.loop_config(serialize=self.serial_prep)
        for p in range(self.n_polygons):
            a = angle[p]
            h = ti.sin(ti.f32(0.5) * a)
            # cos(a) - 1 as -2 sin^2(a/2): exactly 0 for a = 0, accurate for small angles
            self.polygon_pose[p] = ti.Vector([offset[p, 0], offset[p, 1], ti.f32(-2.0) * h * h, ti.sin(a)])
        ti.loop_config(serialize=self.serial_prep)
        for k in range(self.n_verts):
            self.vert_pos[k] = self._moved(self.vert_home[k], self.vert_polygon[k])

    @ti.kernel
    def _place_anchored(self, n: ti.i32, templates: ti.types.ndarray(dtype=ti.i32, ndim=1),
                        radius: ti.types.ndarray(dtype=ti.f32, ndim=1),
                        colors: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        half = ti.f32(0.5)
        ti.loop_config(serialize=self.serial_prep)
        for s in range(n):
            t = templates[s]
            e = self.anchored_ends[t]
            q = self.anchored_polygons[t]
            p0 = ti.Vector([e[0], e[1]])
            p1 = ti.Vector([e[2], e[3]])
            m0 = p0
            m1 = p1
            if q[0] == q[1]:
                m0 = self._moved(p0, q[0])
            else:
                m0 = half * (self._moved(p0, q[0]) + self._moved(p0, q[1]))
            if q[2] == q[3]:
                m1 = self._moved(p1, q[2])
            else:
                m1 = half * (self._moved(p1, q[2]) + self._moved(p1, q[3]))
            self.segment_ends[s] = ti.Vector([m0.x, m0.y, m1.x, m1.y])
            self.segment_radius[s] = radius[s]
            self.segment_color[s] = colors[s]

    @ti.kernel
    def _prepare_polygons(self, colors: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        ti.loop_config(serialize=self.serial_prep)
        for k in range(self.n_verts):
            a = self.vert_pos[k]
            b = self.vert_pos[self.vert_next[k]]
            # the same edge seen from the neighbour polygon runs the other way: order the
            # end points so both polygons compute bit-identical scan-line crossings
            if a.y > b.y or (a.y == b.y and a.x > b.x):
                a, b = b, a
            self.edge_ends[k] = ti.Vector([a.y, b.y, a.x, b.x])
            dxdy = ti.f32(0.0)
            if b.y - a.y > ti.f32(1e-6):
                dxdy = (b.x - a.x) / (b.y - a.y)
            self.edge_dxdy[k] = dxdy
        ti.loop_config(serialize=self.serial_prep)
        for p in range(self.n_polygons):
            o0 = self.polygon_offset[p]
            ymin = self.vert_pos[o0].y
            ymax = ymin
            top = o0
            bottom = o0
            for k in range(o0 + 1, self.polygon_offset[p + 1]):
                y = self.vert_pos[k].y
                if y < ymin:
                    ymin = y
                    top = k
                if y > ymax:
                    ymax = y
                    bottom = k
            self.polygon_yrange[p] = ti.Vector([ymin, ymax])
            self.polygon_ends[p] = ti.Vector([top, bottom])
            self.polygon_color[p] = colors[p]

    @ti.kernel
    def _load_segments(self, n: ti.i32, ends: ti.types.ndarray(dtype=ti.f32, ndim=2),
                       radius: ti.types.ndarray(dtype=ti.f32, ndim=1),
                       colors: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for s in range(n):
            self.segment_ends[s] = ti.Vector([ends[s, 0], ends[s, 1], ends[s, 2], ends[s, 3]])
            self.segment_radius[s] = radius[s]
            self.segment_color[s] = colors[s]

    @ti.func
    def _polygon_rows(self, p):
        """Pixel rows (first, last) whose centres polygon p may cover (first > last: none)."""
        half = ti.f32(0.5)
        grow = ti.f32(GROW)
        yr = self.polygon_yrange[p]
        y_lo = ti.max(0, ti.cast(ti.ceil(yr[0] - half - grow), ti.i32))
        y_hi = ti.min(self.height - 1, ti.cast(ti.floor(yr[1] - half + grow), ti.i32))
        return y_lo, y_hi

    @ti.func
    def _segment_rows(self, s):
        """Pixel rows (first, last) that segment s may cover (first > last: none)."""
        half = ti.f32(0.5)
        e = self.segment_ends[s]
        r = self.segment_radius[s]
        y_lo = ti.max(0, ti.cast(ti.ceil(ti.min(e[1], e[3]) - r - half), ti.i32))
        y_hi = ti.min(self.height - 1, ti.cast(ti.floor(ti.max(e[1], e[3]) + r - half), ti.i32))
        return y_lo, y_hi

    @ti.func
    def _prev(self, k, o0, o1):
        """The vertex before vertex k of the polygon whose vertices are o0..o1-1."""
        return ti.select(k == o0, o1 - 1, k - 1)

    @ti.func
    def _edge_span(self, k, y1, y2, xl, xr):
        """Widen the span (xl, xr) by edge k -> next(k) between the heights y1 < y2."""
        zero = ti.f32(0.0)
        e = self.edge_ends[k]                      # (ya, yb, xa, xb), ya <= yb
        lo = xl
        hi = xr
        if e[1] - e[0] > ti.f32(1e-6):
            x1 = e[2] + ti.math.clamp(y1 - e[0], zero, e[1] - e[0]) * self.edge_dxdy[k]
            x2 = e[2] + ti.math.clamp(y2 - e[0], zero, e[1] - e[0]) * self.edge_dxdy[k]
            lo = ti.min(lo, ti.min(x1, x2))
            hi = ti.max(hi, ti.max(x1, x2))
        else:                                      # horizontal edge: all of it
            lo = ti.min(lo, ti.min(e[2], e[3]))
            hi = ti.max(hi, ti.max(e[2], e[3]))
        return lo, hi

    @ti.func
    def _fill_polygon(self, p, y_from, y_to, atomic: ti.template()):
        """Mark the pixel centres of rows y_from..y_to inside polygon p, grown by GROW, with
        max(id, p).

        A convex polygon's outline is two chains of edges from its top vertex to its bottom
        one. Row y covers the span of the polygon over the heights yc -/+ GROW (yc the row's
        centre): the edges of each chain met between those heights. Two walkers per chain
        (one per height) move down monotonically, so a row costs O(1) edges: chain A runs
        along the vertex order (edge a -> next(a)), chain B against it (edge prev(b) -> b).
        """
        grow = ti.f32(GROW)
        half = ti.f32(0.5)
        o0 = self.polygon_offset[p]
        o1 = self.polygon_offset[p + 1]
        ends = self.polygon_ends[p]
        bottom = ends[1]
        a1 = ends[0]
        a2 = ends[0]
        b1 = ends[0]
        b2 = ends[0]
        y_lo, y_hi = self._polygon_rows(p)
        for y in range(ti.max(y_lo, y_from), ti.min(y_hi, y_to) + 1):
            y1 = ti.cast(y, ti.f32) + half - grow
            y2 = y1 + grow + grow
            while self.vert_next[a1] != bottom and self.vert_pos[self.vert_next[a1]].y < y1:
                a1 = self.vert_next[a1]
            while self.vert_next[a2] != bottom and self.vert_pos[self.vert_next[a2]].y < y2:
                a2 = self.vert_next[a2]
            while self._prev(b1, o0, o1) != bottom and self.vert_pos[self._prev(b1, o0, o1)].y < y1:
                b1 = self._prev(b1, o0, o1)
            while self._prev(b2, o0, o1) != bottom and self.vert_pos[self._prev(b2, o0, o1)].y < y2:
                b2 = self._prev(b2, o0, o1)
            xl, xr = self._edge_span(a1, y1, y2, ti.f32(3.0e38), ti.f32(-3.0e38))
            k = a1
            while k != a2:                         # usually none: a vertex within the row
                k = self.vert_next[k]
                xl, xr = self._edge_span(k, y1, y2, xl, xr)
            v = b1
            xl, xr = self._edge_span(self._prev(v, o0, o1), y1, y2, xl, xr)
            while v != b2:
                v = self._prev(v, o0, o1)
                xl, xr = self._edge_span(self._prev(v, o0, o1), y1, y2, xl, xr)
            if xl <= xr:
                x_lo = ti.max(0, ti.cast(ti.ceil(xl - half - grow), ti.i32))
                x_hi = ti.min(self.width - 1, ti.cast(ti.floor(xr - half + grow), ti.i32))
                for x in range(x_lo, x_hi + 1):
                    if ti.static(atomic):
                        ti.atomic_max(self.pixel_polygon[y, x], p)
                    else:                          # this thread owns the row: plain max
                        self.pixel_polygon[y, x] = ti.max(self.pixel_polygon[y, x], p)

    @ti.func
    def _draw_segment(self, s, y_from, y_to, atomic: ti.template()):
        """Merge segment s's coverage keys into rows y_from..y_to of pixel_line by maximum."""
        half = ti.f32(0.5)
        zero = ti.f32(0.0)
        one = ti.f32(1.0)
        e = self.segment_ends[s]
        r = self.segment_radius[s]
        steep = ti.abs(e[3] - e[1]) > ti.abs(e[2] - e[0])
        # (u, v): u along the segment's major axis, v along the minor one; the inner loop
        # runs along u, the outer one over the few pixel rows (or columns) of v
        u0, v0, u1, v1 = e[0], e[1], e[2], e[3]
        n_u, n_v = self.width, self.height
        if steep:
            u0, v0, u1, v1 = e[1], e[0], e[3], e[2]
            n_u, n_v = self.height, self.width
        if u0 > u1:
            u0, v0, u1, v1 = u1, v1, u0, v0
        length = ti.sqrt((u1 - u0) * (u1 - u0) + (v1 - v0) * (v1 - v0))
        cu = one                                   # unit direction (cu >= 1/sqrt(2))
        cv = zero
        if length > ti.f32(1e-6):
            cu = (u1 - u0) / length
            cv = (v1 - v0) / length
        inv_cv = zero
        if ti.abs(cv) > ti.f32(1e-6):
            inv_cv = one / cv
        iv_lo = ti.max(0, ti.cast(ti.ceil(ti.min(v0, v1) - r - half), ti.i32))
        iv_hi = ti.min(n_v - 1, ti.cast(ti.floor(ti.max(v0, v1) + r - half), ti.i32))
        if not steep:                              # v is the row
            iv_lo = ti.max(iv_lo, y_from)
            iv_hi = ti.min(iv_hi, y_to)
        for iv in range(iv_lo, iv_hi + 1):
            dvc = ti.cast(iv, ti.f32) + half - v0
            # the pixels of this row (column) within r of the infinite line, and of the caps
            ua = u0 - r
            ub = u1 + r
            if inv_cv != zero:
                w0 = u0 + (dvc * cu - r) * inv_cv
                w1 = u0 + (dvc * cu + r) * inv_cv
                ua = ti.max(ua, ti.min(w0, w1))
                ub = ti.min(ub, ti.max(w0, w1))
            iu_lo = ti.max(0, ti.cast(ti.ceil(ua - half), ti.i32))
            iu_hi = ti.min(n_u - 1, ti.cast(ti.floor(ub - half), ti.i32))
            if steep:                              # u is the row
                iu_lo = ti.max(iu_lo, y_from)
                iu_hi = ti.min(iu_hi, y_to)
            duc = ti.cast(iu_lo, ti.f32) + half - u0
            along = duc * cu + dvc * cv            # coordinate along the segment
            perp = dvc * cu - duc * cv             # signed distance from its line
            for iu in range(iu_lo, iu_hi + 1):
                off = along - ti.math.clamp(along, zero, length)
                d2 = off * off + perp * perp
                # coverage in 1/255: 255 in the core, 0 beyond r (branch-free: the edges of
                # a line would make branches mispredict at every row)
                c = ti.cast(ti.math.clamp((r - ti.sqrt(d2)) * ti.f32(255.0) + half, zero,
                                          ti.f32(255.0)), ti.i32)
                y = ti.select(steep, iu, iv)
                x = ti.select(steep, iv, iu)
                if ti.static(atomic):
                    if c > 0:
                        key = (c << 23) | s
                        if key > self.pixel_line[y, x]:
                            ti.atomic_max(self.pixel_line[y, x], key)
                else:                              # this thread owns the row: plain max
                    key = ti.select(c > 0, (c << 23) | s, -1)
                    self.pixel_line[y, x] = ti.max(self.pixel_line[y, x], key)
                along += cu
                perp -= cv

    @ti.kernel
    def _bin(self, n_poly: ti.i32, n_seg: ti.i32) -> ti.i32:
        """Counting sort of the primitives into bands; returns the lists' total length
        (the lists are filled only when it fits the capacity)."""
        band = ti.static(BAND_ROWS)
        ti.loop_config(serialize=self.serial_prep)
        for b in range(self.n_bands):
            self.band_count[b] = 0
        ti.loop_config(serialize=self.serial_prep)
        for p in range(n_poly):
            y_lo, y_hi = self._polygon_rows(p)
            if y_lo <= y_hi:
                for b in range(y_lo // band, y_hi // band + 1):
                    ti.atomic_add(self.band_count[b], 1)
        ti.loop_config(serialize=self.serial_prep)
        for s in range(n_seg):
            y_lo, y_hi = self._segment_rows(s)
            if y_lo <= y_hi:
                for b in range(y_lo // band, y_hi // band + 1):
                    ti.atomic_add(self.band_count[b], 1)
        ti.loop_config(serialize=True)
        for b in range(self.n_bands):
            if b == 0:
                self.band_offset[0] = 0
            self.band_offset[b + 1] = self.band_offset[b] + self.band_count[b]
            self.band_count[b] = 0
        self.band_total[None] = self.band_offset[self.n_bands]
        ti.loop_config(serialize=self.serial_prep)
        for p in range(n_poly):
            if self.band_total[None] <= self.band_capacity:
                y_lo, y_hi = self._polygon_rows(p)
                if y_lo <= y_hi:
                    for b in range(y_lo // band, y_hi // band + 1):
                        slot = ti.atomic_add(self.band_count[b], 1)
                        self.band_items[self.band_offset[b] + slot] = p
        ti.loop_config(serialize=self.serial_prep)
        for s in range(n_seg):
            if self.band_total[None] <= self.band_capacity:
                y_lo, y_hi = self._segment_rows(s)
                if y_lo <= y_hi:
                    for b in range(y_lo // band, y_hi // band + 1):
                        slot = ti.atomic_add(self.band_count[b], 1)
                        self.band_items[self.band_offset[b] + slot] = n_poly + s
        return self.band_total[None]

    @ti.func
    def _draw_band(self, b, n_poly):
        """Draw the rows of band b: its polygons, then its segments (order-free)."""
        y_from = b * ti.static(BAND_ROWS)
        y_to = ti.min(self.height, y_from + ti.static(BAND_ROWS)) - 1
        for k in range(self.band_offset[b], self.band_offset[b + 1]):
            item = self.band_items[k]
            if item < n_poly:
                self._fill_polygon(item, y_from, y_to, False)
        for k in range(self.band_offset[b], self.band_offset[b + 1]):
            item = self.band_items[k]
            if item >= n_poly:
                self._draw_segment(item - n_poly, y_from, y_to, False)
        return y_from, y_to

    @ti.kernel
    def _raster_bands(self, n_poly: ti.i32):
        # one band per block of _SPREAD iterations (see _SPREAD): only the first works
        for t in range(self.n_bands * ti.static(_SPREAD)):
            if t % ti.static(_SPREAD) == 0:
                self._draw_band(t // ti.static(_SPREAD), n_poly)

    @ti.kernel
    def _render_bands(self, n_poly: ti.i32, out: ti.types.ndarray(dtype=ti.u8, ndim=1),
                      background: ti.i32):
        # drawing and resolving a band in one go, while its rows are in the cache; one
        # band per block of _SPREAD iterations (see _SPREAD): only the first works
        for t in range(self.n_bands * ti.static(_SPREAD)):
            if t % ti.static(_SPREAD) == 0:
                y_from, y_to = self._draw_band(t // ti.static(_SPREAD), n_poly)
                for y in range(y_from, y_to + 1):
                    for x in range(self.width):
                        self._write(out, y, x, self._pixel(y, x, background))

    @ti.kernel
    def _render_bands_yuv(self, n_poly: ti.i32, out: ti.types.ndarray(dtype=ti.u8, ndim=1),
                          yuv: ti.types.ndarray(dtype=ti.u8, ndim=1), background: ti.i32):
        # _render_bands, resolving the band by 2 x 2 blocks that also give the yuv420p
        # planes (BAND_ROWS and the height are even, so a block never straddles two bands)
        w = self.width
        wc = self.width // 2
        n_luma = self.height * self.width
        n_chroma = (self.height // 2) * wc
        for t in range(self.n_bands * ti.static(_SPREAD)):
            if t % ti.static(_SPREAD) == 0:
                y_from, y_to = self._draw_band(t // ti.static(_SPREAD), n_poly)
                for cy in range(y_from // 2, (y_to + 1) // 2):
                    for cx in range(wc):
                        sr = 0
                        sg = 0
                        sb = 0
                        for dy, dx in ti.static(ti.ndrange(2, 2)):
                            y = 2 * cy + dy
                            x = 2 * cx + dx
                            c = self._pixel(y, x, background)
                            self._write(out, y, x, c)
                            r = (c >> 16) & 255
                            g = (c >> 8) & 255
                            b = c & 255
                            yuv[y * w + x] = ti.cast(luma(r, g, b), ti.u8)
                            sr += r
                            sg += g
                            sb += b
                        cb, cr = chroma(sr, sg, sb)
                        yuv[n_luma + cy * wc + cx] = ti.cast(cb, ti.u8)
                        yuv[n_luma + n_chroma + cy * wc + cx] = ti.cast(cr, ti.u8)

    @ti.kernel
    def _fill_polygons_atomic(self, n: ti.i32):
        for p in range(n):
            self._fill_polygon(p, 0, self.height - 1, True)

    @ti.kernel
    def _draw_segments_atomic(self, n: ti.i32):
        for s in range(n):
            self._draw_segment(s, 0, self.height - 1, True)

    @ti.func
    def _pixel(self, y, x, background):
        """Packed colour of pixel (y, x): the winning line blended over the polygon (or the
        background) in integer arithmetic, exact and order-free; clears the buffers."""
        p = self.pixel_polygon[y, x]
        col = background
        if p >= 0:
            col = self.polygon_color[p]
        key = self.pixel_line[y, x]
        if key >= 0:
            cov = key >> 23
            top = self.segment_color[key & ti.static(_ID_MASK)]
            if cov == 255:
                col = top
            else:
                col = (_blend(col >> 16, top >> 16, cov) << 16) | (_blend(col >> 8, top >> 8, cov) << 8) \
                    | _blend(col, top, cov)
        self.pixel_polygon[y, x] = -1
        self.pixel_line[y, x] = -1
        return col

    @ti.func
    def _write(self, out: ti.template(), y, x, c):
        """Store packed colour c at pixel (y, x) of the flat (H * W * 3) RGB array out."""
        i = (y * self.width + x) * 3
        out[i] = ti.cast((c >> 16) & 255, ti.u8)
        out[i + 1] = ti.cast((c >> 8) & 255, ti.u8)
        out[i + 2] = ti.cast(c & 255, ti.u8)

    @ti.kernel
    def _resolve_to(self, out: ti.types.ndarray(dtype=ti.u8, ndim=1), background: ti.i32):
        for y, x in self.pixel_polygon:
            self._write(out, y, x, self._pixel(y, x, background))

    @ti.kernel
    def _resolve_field(self, background: ti.i32):
        for y, x in self.pixel_polygon:
            c = self._pixel(y, x, background)
            self.image[y, x] = ti.Vector([(c >> 16) & 255, (c >> 8) & 255, c & 255], ti.u8)
