"""The vectorizable random lattice and its beam network, built with numpy and scipy.

MODEL.md §1: one Voronoi seed per unit plaquette of an L x L grid, drawn uniformly in a
centred square of side ``a``; the Voronoi cells are clipped exactly to [0, L]^2 (by
mirroring the seeds across the four sides, which makes each side a cell boundary).
MODEL.md §2: a beam joins every pair of polygons that share an edge longer than
``edge_tol``; its constants are computed here, once.

Everything is a flat numpy array named ``polygon_*`` or ``beam_*``; polygons are
numbered in the order of their seeds, beams are sorted by (i, j) with i < j.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import Voronoi

from .errors import InputFileError, ParameterError
from .params import Params

__all__ = ["Lattice", "build_lattice", "voronoi_lattice", "random_seeds", "load_seeds",
           "polygon_geometry", "draw_thresholds", "seed_streams", "check_memory", "memory_needed",
           "physical_memory"]


@dataclass
class Lattice:
    """A clipped Voronoi layer and its beams (static geometry, CGS units, l = 1 cm).

    Polygon arrays have length N, beam arrays length B.
    """

    L: int
    seeds: np.ndarray               #: (N, 2) f64, Voronoi seeds [cm]
    polygon_vert_offset: np.ndarray  #: (N+1,) i64, CSR offsets into polygon_verts
    polygon_verts: np.ndarray        #: (V, 2) f64, vertices, counter-clockwise per polygon [cm]
    polygon_area: np.ndarray         #: (N,) f64, A_i [cm^2]
    polygon_centroid: np.ndarray     #: (N, 2) f64, r_i^0 [cm]
    polygon_inertia_area: np.ndarray  #: (N,) f64, polar second moment of area about the centroid [cm^4]
    polygon_radius: np.ndarray       #: (N,) f64, R_i = sqrt(A_i / pi) [cm]
    polygon_boundary: np.ndarray     #: (N,) bool, a vertex on the sample perimeter: fixed
    beam_i: np.ndarray               #: (B,) i32, first polygon (i < j)
    beam_j: np.ndarray               #: (B,) i32, second polygon
    beam_edge: np.ndarray            #: (B, 2, 2) f64, end points of the shared Voronoi edge [cm]

    @property
    def n_polygons(self) -> int:
        return len(self.polygon_area)

    @property
    def n_beams(self) -> int:
        return len(self.beam_i)

    def polygon(self, k: int) -> np.ndarray:
        """Vertices (n, 2) of polygon k, counter-clockwise."""
        return self.polygon_verts[self.polygon_vert_offset[k]:self.polygon_vert_offset[k + 1]]

    @property
    def beam_l0(self) -> np.ndarray:
        """(B,) initial beam length l_0 = |r_j^0 - r_i^0| [cm]."""
        d = self.polygon_centroid[self.beam_j] - self.polygon_centroid[self.beam_i]
        return np.hypot(d[:, 0], d[:, 1])

    @property
    def beam_S0(self) -> np.ndarray:
        """(B,) cross-section S_0 = shared edge length x h, h = 1 cm [cm^2]."""
        e = self.beam_edge[:, 1] - self.beam_edge[:, 0]
        return np.hypot(e[:, 0], e[:, 1])

    def beam_constants(self, E: float, G: float) -> dict[str, np.ndarray]:
        """Per-beam elastic constants of MODEL §2 (CGS).

        Returns ``l0`` [cm], ``S0`` [cm^2], ``I`` [cm^4] = h S0^3 / 12, ``D_b`` = E S0 / l0
        [dyn/cm], ``b`` = l0 / (G S0), ``c`` = l0^3 / (E I), ``beta`` = 1 / (b + c/12)
        [dyn/cm] and ``d`` = beta (b/c + 1/3) [dyn/cm].
        """
        l0, S0 = self.beam_l0, self.beam_S0
        h = 1.0
        inertia = h * S0**3 / 12.0
        b = l0 / (G * S0)
        c = l0**3 / (E * inertia)
        beta = 1.0 / (b + c / 12.0)
        d = beta * (b / c + 1.0 / 3.0)
        return {"l0": l0, "S0": S0, "I": inertia, "D_b": E * S0 / l0, "b": b, "c": c,
                "beta": beta, "d": d}


# ---------------------------------------------------------------------------- seeds
def seed_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Two independent generators from one integer seed: (lattice, thresholds)."""
    ss_lattice, ss_thresholds = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(ss_lattice), np.random.default_rng(ss_thresholds)


def random_seeds(L: int, a: float, rng: np.random.Generator) -> np.ndarray:
    """One point per unit plaquette, uniform in a centred square of side ``a``.

    Polygon k = iy * L + ix sits in plaquette (ix, iy). Returns (L*L, 2) [cm].
    """
    iy, ix = np.divmod(np.arange(L * L), L)
    centre = np.stack([ix + 0.5, iy + 0.5], axis=1)
    return centre + a * (rng.random((L * L, 2)) - 0.5)


def _not_a_seeds_file(p: Path) -> str | None:
    """Why ``p`` cannot be read as a seeds file (a directory, missing, not a regular
    file), or None where it is a file. A relative path is taken from the current folder
    (also one in a config file): where it is missing, the message names that folder."""
    if p.is_file():
        return None
    if p.is_dir():
        return f"seeds file {str(p)!r} is a directory, not a file; give a .npy, .csv or .txt file of N x 2 seeds"
    if p.exists():
        return f"seeds file {str(p)!r} is not a regular file; give a .npy, .csv or .txt file of N x 2 seeds"
    if p.is_absolute():
        return f"seeds file {str(p)!r} does not exist"
    return (f"seeds file {str(p)!r} does not exist in {os.path.abspath(os.curdir)!r} (a relative path is "
            f"taken from the current folder, also in a config file)")


def load_seeds(path: str | Path, L: int) -> np.ndarray:
    """Read user seeds (N x 2) from ``.npy``, ``.csv`` or ``.txt``; check they are real
    numbers and lie in (0, L)^2."""
    p = Path(path)
    why = _not_a_seeds_file(p)
    if why is not None:
        raise InputFileError(why)
    try:
        if p.suffix == ".npy":
            pts = np.load(p, allow_pickle=False)
        elif p.suffix == ".csv":
            pts = np.loadtxt(p, delimiter=",", ndmin=2, comments="#")
        elif p.suffix == ".txt":
            pts = np.loadtxt(p, ndmin=2, comments="#")
        else:
            raise InputFileError(f"seeds file {str(p)!r}: unknown format {p.suffix!r}; use .npy, .csv or .txt")
    except InputFileError:
        raise
    except Exception as exc:  # numpy raises ValueError/OSError/EOFError on bad files
        raise InputFileError(f"seeds file {str(p)!r} cannot be read: {exc}") from None
    pts = np.asarray(pts)
    if pts.dtype.kind == "c":
        raise InputFileError(f"seeds file {str(p)!r} holds complex values (dtype {pts.dtype}); expected N x 2 "
                             f"real numbers")
    if pts.dtype.kind not in "iuf":            # strings, bytes, structured records, dates, booleans
        raise InputFileError(f"seeds file {str(p)!r} holds non-numeric values (dtype {pts.dtype}); "
                             f"expected N x 2 numbers")
    pts = pts.astype(float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise InputFileError(f"seeds file {str(p)!r} holds an array of shape {pts.shape}; expected N x 2 with N >= 2")
    if not np.all(np.isfinite(pts)):
        raise InputFileError(f"seeds file {str(p)!r} holds non-finite coordinates")
    outside = ~np.all((pts > 0) & (pts < L), axis=1)
    if outside.any():
        k = int(np.argmax(outside))
        raise InputFileError(
            f"seeds file {str(p)!r}: seed {k} at ({pts[k, 0]:g}, {pts[k, 1]:g}) is outside the sample "
            f"(0, {L})^2; set the lattice size with --L")
    if len(np.unique(pts, axis=0)) != len(pts):
        raise InputFileError(f"seeds file {str(p)!r} holds duplicate seeds")
    return pts


# ------------------------------------------------------------------------ geometry
def polygon_geometry(verts: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Area, centroid and polar second moment of area about the centroid of a simple
    counter-clockwise polygon (exact shoelace formulas)."""
    o = verts.mean(axis=0)
    x, y = (verts - o).T
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cy = ((y + yn) * cross).sum() / (6.0 * area)
    ixx = ((y * y + y * yn + yn * yn) * cross).sum() / 12.0
    iyy = ((x * x + x * xn + xn * xn) * cross).sum() / 12.0
    j_origin = ixx + iyy
    j_centroid = j_origin - area * (cx * cx + cy * cy)
    return float(area), np.array([cx, cy]) + o, float(j_centroid)


def _centred_rows(here: np.ndarray, succ: np.ndarray, count: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of polygons (see :func:`_padded`) about each polygon's vertex mean: the means
    (n, 2) and the rows of the vertices and of their successors minus the mean, zero
    beyond each ``count``."""
    valid = (np.arange(here.shape[1])[None, :] < count[:, None])[..., None]
    o = _sum_columns(here) / count[:, None]
    return o, np.where(valid, here - o[:, None, :], 0.0), np.where(valid, succ - o[:, None, :], 0.0)


def _orientation(pv: np.ndarray) -> float:
    """Twice the signed area of polygon ``pv`` (k, 2) about its vertex mean: > 0 when
    counter-clockwise."""
    sx, sy = (pv - pv.mean(0)).T
    return float((sx * np.roll(sy, -1) - np.roll(sx, -1) * sy).sum())


def _orientation_rows(here: np.ndarray, succ: np.ndarray, count: np.ndarray) -> np.ndarray:
    """:func:`_orientation` of many polygons at once (rows as in :func:`_padded`)."""
    _, r, rn = _centred_rows(here, succ, count)
    return _sum_columns(r[..., 0] * rn[..., 1] - rn[..., 0] * r[..., 1])


def _polygon_geometry_rows(here: np.ndarray, succ: np.ndarray, count: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`polygon_geometry` of many polygons at once (rows as in :func:`_padded`): the
    same operations in the same order, so the same numbers."""
    o, r, rn = _centred_rows(here, succ, count)
    x, y, xn, yn = r[..., 0], r[..., 1], rn[..., 0], rn[..., 1]
    cross = x * yn - xn * y
    area = _sum_columns(cross) / 2.0
    cx = _sum_columns((x + xn) * cross) / (6.0 * area)
    cy = _sum_columns((y + yn) * cross) / (6.0 * area)
    ixx = _sum_columns((y * y + y * yn + yn * yn) * cross) / 12.0
    iyy = _sum_columns((x * x + x * xn + xn * xn) * cross) / 12.0
    j_origin = ixx + iyy
    j_centroid = j_origin - area * (cx * cx + cy * cy)
    return area, np.stack([cx, cy], axis=1) + o, j_centroid


def _padded(flat: np.ndarray, start: np.ndarray, count: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows (n, width, 2) of the polygons' vertices ``flat[start[k]:start[k] + count[k]]``,
    zero beyond each count, and the rows (n, width, 2) of each vertex's successor around
    its polygon (zero beyond the count)."""
    n = len(count)
    row = np.repeat(np.arange(n), count)
    col = np.arange(len(row)) - np.repeat(np.cumsum(count) - count, count)
    src = np.repeat(start, count) + col
    here = np.zeros((n, width, 2))
    succ = np.zeros((n, width, 2))
    here[row, col] = flat[src]
    succ[row, col] = flat[src - col + (col + 1) % np.repeat(count, count)]
    return here, succ


def _sum_columns(a: np.ndarray) -> np.ndarray:
    """Sum over axis 1 from the first column to the last, in that order: the order of
    ``numpy.sum`` over a polygon's vertices (fewer than 8: below its pairwise blocks), so
    that the per-row sums equal the per-polygon ones bit for bit."""
    out = a[:, 0].copy()
    for k in range(1, a.shape[1]):
        out = out + a[:, k]
    return out


#: two vertices of a cell nearer than this are one vertex (scipy gives cocircular seeds'
#: Voronoi vertex several times, e.g. at a = 0) [l]: MODEL §2's 1e-9 l
REPEATED_VERTEX_TOL = 1e-9

#: polygons with fewer vertices are handled in rows of this width (numpy sums them in
#: order); the rare larger ones polygon by polygon
_ROW = 8


def voronoi_lattice(seeds: np.ndarray, L: int, edge_tol: float = 1e-9) -> Lattice:
    """Voronoi tessellation of ``seeds`` clipped exactly to [0, L]^2, with its beams.

    Each cell's vertices are scipy's, with repeated ones (within
    :data:`REPEATED_VERTEX_TOL`, or ``edge_tol`` if smaller; from cocircular seeds) dropped,
    ordered counter-clockwise; its area, centroid and polar second moment are
    :func:`polygon_geometry`'s, computed for all cells at once (the same numbers, bit for
    bit: tests/test_mechanics.py). A shared edge of length ``edge_tol`` [l] or less carries
    no beam but stays an edge of both cells, so that the cells tile the square whatever
    ``edge_tol`` is.
    """
    seeds = np.asarray(seeds, dtype=float)
    n = len(seeds)
    x, y = seeds.T
    mirrors = [np.stack([-x, y], 1), np.stack([2 * L - x, y], 1),
               np.stack([x, -y], 1), np.stack([x, 2 * L - y], 1)]
    vor = Voronoi(np.concatenate([seeds, *mirrors]))
    vv = vor.vertices.copy()
    # snap vertices that lie on the perimeter onto it exactly
    snap = 1e-9 * max(L, 1)
    for col in (0, 1):
        vv[np.abs(vv[:, col]) < snap, col] = 0.0
        vv[np.abs(vv[:, col] - L) < snap, col] = float(L)

    regions = [vor.regions[r] for r in vor.point_region[:n]]
    count = np.array([len(r) for r in regions], dtype=np.int64)
    index = np.fromiter(itertools.chain.from_iterable(regions), dtype=np.int64, count=int(count.sum()))
    start = np.cumsum(count) - count
    unbounded = np.zeros(n, dtype=bool)
    np.logical_or.at(unbounded, np.repeat(np.arange(n), count), index < 0)
    bad = unbounded | (count < 3)
    if bad.any():
        raise ParameterError(f"Voronoi cell of seed {int(np.argmax(bad))} is unbounded or degenerate; "
                             f"check the seeds")
    pv = vv[index]
    # drop repeated vertices (cocircular seeds, e.g. a = 0): a vertex as close as
    # REPEATED_VERTEX_TOL (or edge_tol, if smaller) to the one before it, then a last vertex
    # as close to the first. Not edge_tol itself: a larger edge_tol only takes beams away,
    # and dropping a vertex of one cell but not of its neighbour would open the tiling
    merge = min(edge_tol, REPEATED_VERTEX_TOL)
    first = np.zeros(len(pv), dtype=bool)
    first[start] = True
    step = pv - np.roll(pv, 1, axis=0)
    keep = first | ~(np.hypot(step[:, 0], step[:, 1]) <= merge)
    owner = np.repeat(np.arange(n), count)
    pv, owner = pv[keep], owner[keep]
    count = np.bincount(owner, minlength=n)
    start = np.cumsum(count) - count
    last = start + count - 1
    gap = pv[start] - pv[last]
    drop = (count > 3) & (np.hypot(gap[:, 0], gap[:, 1]) <= merge)
    keep = np.ones(len(pv), dtype=bool)
    keep[last[drop]] = False
    pv = pv[keep]
    count = count - drop
    start = np.cumsum(count) - count

    # counter-clockwise: reverse the cells of negative orientation
    rows = np.flatnonzero(count < _ROW)
    big = np.flatnonzero(count >= _ROW)
    turn = np.zeros(n)
    turn[rows] = _orientation_rows(*_padded(pv, start[rows], count[rows], _ROW - 1), count[rows])
    for k in big:
        turn[k] = _orientation(pv[start[k]:start[k] + count[k]])
    owner = np.repeat(np.arange(n), count)
    pos = np.arange(len(pv)) - start[owner]
    pv = pv[start[owner] + np.where(turn[owner] < 0, count[owner] - 1 - pos, pos)]

    offsets = np.concatenate([[0], np.cumsum(count)]).astype(np.int64)
    area, cen, jarea = np.empty(n), np.empty((n, 2)), np.empty(n)
    area[rows], cen[rows], jarea[rows] = _polygon_geometry_rows(*_padded(pv, start[rows], count[rows], _ROW - 1),
                                                                count[rows])
    for k in big:
        area[k], cen[k], jarea[k] = polygon_geometry(pv[start[k]:start[k] + count[k]])
    on_side = np.any((pv == 0.0) | (pv == float(L)), axis=1)
    boundary = np.zeros(n, dtype=bool)
    np.logical_or.at(boundary, owner, on_side)

    rp = vor.ridge_points
    rv = np.asarray(vor.ridge_vertices)
    inner = (rp[:, 0] < n) & (rp[:, 1] < n) & (rv.min(axis=1) >= 0)
    rp, rv = rp[inner], rv[inner]
    edge = vv[rv]                                     # (R, 2, 2)
    length = np.hypot(*(edge[:, 1] - edge[:, 0]).T)
    ok = length > edge_tol
    rp, edge = rp[ok], edge[ok]
    bi, bj = rp.min(axis=1), rp.max(axis=1)
    order = np.lexsort((bj, bi))
    return Lattice(
        L=int(L), seeds=seeds, polygon_vert_offset=offsets,
        polygon_verts=pv, polygon_area=area, polygon_centroid=cen,
        polygon_inertia_area=jarea, polygon_radius=np.sqrt(area / math.pi),
        polygon_boundary=boundary, beam_i=bi[order].astype(np.int32),
        beam_j=bj[order].astype(np.int32), beam_edge=edge[order])


#: memory for building one lattice [bytes per polygon], at its peak: 626 MB more for L = 320
#: than for L = 160 (peak resident sizes, ``/usr/bin/time -f %M``), rounded up
BUILD_BYTES_PER_POLYGON = 9_000
#: memory a run holds per polygon of each sample [bytes]: its lattice, layer and engine
#: fields; 166 MB more for a batch of 8 L = 80 samples than for one, rounded up
HELD_BYTES_PER_POLYGON = 4_000


def physical_memory() -> int | None:
    """This machine's physical memory [bytes], or None where the OS does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def memory_needed(L: int, samples: int = 1) -> int:
    """Memory [bytes] that building and running ``samples`` layers of L x L polygons at once
    takes, at most (one lattice built at a time)."""
    return L * L * (BUILD_BYTES_PER_POLYGON + HELD_BYTES_PER_POLYGON * samples)


def check_memory(L: int, samples: int = 1) -> None:
    """Stop with a ParameterError naming L (or the batch) when building and running
    ``samples`` layers of L x L polygons would need more memory than the machine has,
    instead of failing deep inside numpy or swapping."""
    total = physical_memory()
    n = L * L
    need = memory_needed(L, samples)
    if total is None or need <= total:
        return
    gib = f"about {need / 2**30:,.0f} GiB, and the machine has {total / 2**30:.0f} GiB"
    one = BUILD_BYTES_PER_POLYGON + HELD_BYTES_PER_POLYGON
    if samples == 1 or n * one > total:
        largest = math.isqrt(total // one)
        raise ParameterError(f"parameter 'L' = {L} is too large for this machine: a layer of {n:,} polygons "
                             f"needs {gib}; allowed here: 3 <= L <= {largest}")
    most = (total // n - BUILD_BYTES_PER_POLYGON) // HELD_BYTES_PER_POLYGON
    raise ParameterError(f"parameter 'batch' = {samples} is too large for this machine: {samples} samples of "
                         f"L = {L} need {gib}; allowed here: at most {most} samples of that size")


def build_lattice(params: Params) -> Lattice:
    """The lattice of a run: the user's seeds file if ``params.seeds`` is set, else the
    random lattice of (L, a) drawn from ``params.seed``."""
    if not isinstance(params, Params):
        raise ParameterError(f"parameter 'params' = {params!r:.200} must be a taichi_shrink.Params (from a dict "
                             f"of values: Params(**values))")
    check_memory(params.L)
    if params.seeds is not None:
        pts = load_seeds(params.seeds, params.L)
    else:
        pts = random_seeds(params.L, params.a, seed_streams(params.seed)[0])
    return voronoi_lattice(pts, params.L, params.edge_tol)


def draw_thresholds(n_beams: int, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Per-beam breaking thresholds (MODEL §4): eps_th and Theta_th [rad], each uniform on
    mean * [1 - delta, 1 + delta], independently, from the seed's threshold stream."""
    rng = seed_streams(params.seed)[1]
    d = params.delta
    u = rng.random((2, n_beams))
    eps = params.eps_th * (1.0 - d + 2.0 * d * u[0])
    theta = params.theta_th_rad * (1.0 - d + 2.0 * d * u[1])
    return eps, theta
