"""Colours of the pictures (MODEL.md §8), as plain numpy functions.

- :func:`strain_colors`: the Fig. 4 palette of a beam's longitudinal strain relative to its
  breaking strain, r = eps_b / eps_th clipped to [0, 1]: yellow (undeformed) -> pink ->
  red -> black (about to break). It is a 256-entry lookup table, so a colour is exactly
  reproducible from r.
- :func:`color_graph` and :func:`fragment_palette`: fragment colours that differ from
  every neighbouring fragment's (greedy colouring of the fragment adjacency graph).

All colours are uint8 RGB triples.
"""

from __future__ import annotations

import colorsys

import numpy as np
import scipy.sparse as sp

__all__ = ["STRAIN_STOPS", "STRAIN_LUT", "strain_ratio", "strain_colors", "color_graph",
           "fragment_palette", "FRAGMENT_COLORS", "COLORS"]

#: (r, RGB) stops of the strain palette; linear interpolation in RGB between them
STRAIN_STOPS: tuple[tuple[float, tuple[int, int, int]], ...] = (
    (0.00, (255, 236, 60)),    # yellow: nearly undeformed
    (0.35, (255, 128, 200)),   # pink
    (0.70, (222, 20, 32)),     # red
    (1.00, (0, 0, 0)),         # black: about to break
)


def _build_lut() -> np.ndarray:
    x = np.linspace(0.0, 1.0, 256)
    pos = np.array([s[0] for s in STRAIN_STOPS])
    rgb = np.array([s[1] for s in STRAIN_STOPS], dtype=float)
    lut = np.stack([np.interp(x, pos, rgb[:, c]) for c in range(3)], axis=1)
    lut = np.rint(lut).astype(np.uint8)
    lut.flags.writeable = False
    return lut


#: (256, 3) uint8: colour of r = k / 255
STRAIN_LUT: np.ndarray = _build_lut()

#: named colours of the modes (RGB)
COLORS: dict[str, tuple[int, int, int]] = {
    "background": (255, 255, 255),   # outside the polygons (opened gaps)
    "polygon_blue": (38, 70, 160),   # Fig. 4 polygons
    "layer": (240, 236, 226),        # Fig. 1c / cracks: the intact layer
    "wall_light": (208, 208, 208),   # cracks mode: the fixed boundary polygons
    "wall": (150, 150, 150),         # fragments mode: the wall, neutral grey
    "crack": (25, 25, 35),           # crack lines
    "boundary_red": (214, 39, 40),   # Fig. 1a: the boundary polygons
    "outline": (80, 80, 80),         # Fig. 1a: polygon outlines
    "beam": (30, 90, 200),           # Fig. 1b: the beam network
    "free": (250, 250, 250),         # Fig. 1a: the free polygons
    "label": (0, 0, 0),              # text
}


def strain_ratio(beam_strain: np.ndarray, eps_th: np.ndarray | float) -> np.ndarray:
    """r = eps_b / eps_th clipped to [0, 1]; compression and NaN give 0."""
    r = np.asarray(beam_strain, dtype=np.float64) / np.asarray(eps_th, dtype=np.float64)
    return np.clip(np.nan_to_num(r, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)


def strain_colors(ratio: np.ndarray | float) -> np.ndarray:
    """Palette colour (..., 3) uint8 of the strain ratio r (clipped to [0, 1])."""
    r = np.clip(np.nan_to_num(np.asarray(ratio, dtype=np.float64), nan=0.0), 0.0, 1.0)
    return STRAIN_LUT[np.rint(r * 255.0).astype(np.intp)]


#: first colours given to fragments: distinct hues, none grey, none near the crack colour
FRAGMENT_COLORS: np.ndarray = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (23, 190, 207),
    (227, 119, 194), (188, 189, 34), (140, 86, 75), (174, 199, 232), (255, 187, 120),
    (152, 223, 138), (197, 176, 213), (255, 152, 150), (158, 218, 229),
], dtype=np.uint8)


def fragment_palette(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct colours: :data:`FRAGMENT_COLORS`, then golden-angle hues."""
    if n <= len(FRAGMENT_COLORS):
        return FRAGMENT_COLORS[:n].copy()
    extra = []
    for k in range(n - len(FRAGMENT_COLORS)):
        h = (0.13 + k * 0.618033988749895) % 1.0
        s = 0.55 + 0.35 * ((k // 7) % 2)
        v = 0.95 - 0.25 * ((k // 3) % 2)
        extra.append(np.rint(np.array(colorsys.hsv_to_rgb(h, s, v)) * 255))
    return np.concatenate([FRAGMENT_COLORS, np.array(extra, dtype=np.uint8)])


def color_graph(n_nodes: int, edges: np.ndarray, *, order: np.ndarray | None = None,
                preferred: np.ndarray | None = None, n_colors: int = len(FRAGMENT_COLORS)
                ) -> np.ndarray:
    """Greedy colouring: an (n_nodes,) int array of colour indices such that the two ends
    of every edge differ.

    Nodes are coloured in ``order`` (default 0..n-1). Each takes its ``preferred`` colour
    (default 0) when no coloured neighbour has it, else the next free index counting up
    cyclically from it among the first ``n_colors``; only when all of those are taken by
    neighbours does it get a new index >= n_colors. A preferred colour derived from a stable
    property of the node (as :class:`~taichi_shrink.viz.frames.FrameRenderer` does with a
    fragment's lowest polygon id) keeps colours steady from one movie frame to the next.

    edges : (E, 2) int node pairs (self-loops and duplicates are ignored)
    """
    n = int(n_nodes)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    e = e[e[:, 0] != e[:, 1]]
    color = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return color
    adj = sp.coo_matrix((np.ones(2 * len(e), dtype=np.int8),
                         (np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]]))),
                        shape=(n, n)).tocsr()
    indptr, indices = adj.indptr, adj.indices
    order = np.arange(n) if order is None else np.asarray(order, dtype=np.int64)
    pref = np.zeros(n, dtype=np.int64) if preferred is None else np.asarray(preferred) % n_colors
    for v in order.tolist():
        lo, hi = indptr[v], indptr[v + 1]
        p = int(pref[v])
        if lo == hi:
            color[v] = p
            continue
        used = color[indices[lo:hi]]
        if not (used == p).any():
            color[v] = p
            continue
        taken = np.zeros(max(n_colors, int(used.max()) + 2), dtype=bool)
        taken[used[used >= 0]] = True
        free = [(p + k) % n_colors for k in range(n_colors) if not taken[(p + k) % n_colors]]
        color[v] = free[0] if free else int(np.argmin(taken[n_colors:])) + n_colors
    return color
