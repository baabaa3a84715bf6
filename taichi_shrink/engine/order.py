"""The order in which the wavefront kernel's engine stores the polygons and beams.

The wavefront kernel (:meth:`~taichi_shrink.engine.engine.Engine._advance_wave`) sweeps
several steps through the layer in blocks of consecutive polygons, each step a lag behind
the one before, and that lag must cover the longest reach of a beam, max |j - i| over the
beams. In the model's order (rows of the seed grid) a few cells touch one two rows away,
so the reach is 2L + 1 polygons although almost every beam reaches about L; the lag, and
with it the band of the layer each thread works through, is twice what the other beams
need (benchmarks/OPTIMISATION.md, entries 49 and 57).

:func:`level_order` numbers the polygons by breadth-first levels instead: level 0 the
polygons of the sample's lowest row, level k + 1 those joined by a beam to level k and not
before, each level from left to right. A beam then joins two polygons of one level or of
two consecutive levels, and reaches about a level's length, ~L.

:func:`storage_model` gives the model in such an order. The engine keeps the model's order
outside (what it reads in and gives out is in the model's order) and keeps every sum as it
was: each beam keeps its ends i and j and its constants, and each polygon its beams' slots
in the model's order, so that every force is summed in the same order and every result is
the same, bit for bit, as in the model's order (tests/test_wavefront.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from .model import Model

__all__ = ["level_order", "storage_model", "reach"]


def reach(beam_i: np.ndarray, beam_j: np.ndarray, order: np.ndarray | None = None) -> int:
    """max |j - i| over the beams [polygons], with the polygons stored in ``order``
    (storage index k holds polygon order[k]; None: the model's order)."""
    bi, bj = np.asarray(beam_i, np.int64), np.asarray(beam_j, np.int64)
    if len(bi) == 0:
        return 0
    if order is not None:
        inv = np.empty(len(order), np.int64)
        inv[order] = np.arange(len(order))
        bi, bj = inv[bi], inv[bj]
    return int(np.abs(bj - bi).max())


def level_order(model: Model) -> np.ndarray | None:
    """A storage order of the polygons (storage index k holds the model's polygon
    order[k]) by breadth-first levels, sample by sample (see the module docstring), or
    None where it does not shorten the beams' reach."""
    N = model.n_polygons
    bi, bj = np.asarray(model.beam_i, np.int64), np.asarray(model.beam_j, np.int64)
    r0 = np.asarray(model.polygon_r0, np.float64)
    offset = np.asarray(model.polygon_offset, np.int64)
    parts = []
    for s in range(model.n_samples):
        lo, hi = int(offset[s]), int(offset[s + 1])
        n = hi - lo
        if n == 0:
            continue
        inside = (bi >= lo) & (bi < hi)
        a, b = bi[inside] - lo, bj[inside] - lo
        y = r0[lo:hi, 1]
        sources = np.flatnonzero(y < y.min() + 1.0)      # the lowest row [cm]
        # levels: distances from a node joined to every source (node n)
        rows = np.concatenate([a, b, np.full(len(sources), n)])
        cols = np.concatenate([b, a, sources])
        graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n + 1, n + 1)).tocsr()
        level = dijkstra(graph, directed=True, indices=n, unweighted=True)[:n]
        level[~np.isfinite(level)] = level[np.isfinite(level)].max() + 1 if np.isfinite(level).any() else 0
        parts.append(lo + np.lexsort((np.arange(n), r0[lo:hi, 0], level)))
    order = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    if reach(bi, bj, order) >= reach(bi, bj):
        return None
    return order


def storage_model(model: Model, order: np.ndarray) -> tuple[Model, np.ndarray]:
    """(the model with its polygons stored in ``order``, the beams' storage order): polygon
    k of the result is the model's polygon order[k]; its beams sorted by their owner, the
    end stored first, min(i, j) (each beam's ends i and j and every constant kept), beam k
    the model's beam beams[k]; each polygon's slots kept in the model's order. ``order``
    must keep each sample's polygons together and the samples in their order."""
    N, B = model.n_polygons, model.n_beams
    order = np.asarray(order, np.int64)
    inv = np.empty(N, np.int64)
    inv[order] = np.arange(N)
    bi, bj = inv[np.asarray(model.beam_i)], inv[np.asarray(model.beam_j)]
    beams = np.lexsort((np.arange(B), np.minimum(bi, bj)))
    # vertices: each polygon's run of them, in storage order
    vo = np.asarray(model.polygon_vert_offset, np.int64)
    nv = np.diff(vo)[order]
    v_off = np.concatenate([[0], np.cumsum(nv)]).astype(np.int32)
    v_src = np.repeat(vo[:-1][order] - v_off[:-1], nv) + np.arange(int(v_off[-1]))
    # slots: each polygon's run of them, in storage order, in the model's order within it
    so = np.asarray(model.polygon_beam_offset, np.int64)
    ns = np.diff(so)
    s_off = np.concatenate([[0], np.cumsum(ns[order])]).astype(np.int32)
    holder = np.repeat(np.arange(N), ns)                   # the model's polygon of each slot
    new_slot = (s_off[inv[holder]] + np.arange(len(holder)) - so[holder]).astype(np.int32)
    polygons = {name: np.asarray(getattr(model, name))[order] for name in (
        "polygon_sample", "polygon_r0", "polygon_mass", "polygon_inertia", "polygon_free",
        "polygon_Ds", "polygon_gamma")}
    per_beam = {name: np.asarray(getattr(model, name))[beams] for name in (
        "beam_sample", "beam_d0", "beam_l0", "beam_Db", "beam_beta", "beam_d", "beam_inv_eps_th2",
        "beam_inv_theta_th", "beam_contact_k", "beam_gap_axis", "beam_gap0", "beam_gap_arm",
        "beam_edge_i", "beam_edge_j", "beam_gap_turn", "beam_gap_margin")}
    stored = dataclasses.replace(
        model, **polygons, **per_beam,
        polygon_vert_offset=v_off, polygon_vert_rel=np.asarray(model.polygon_vert_rel)[v_src],
        polygon_beam_offset=s_off, polygon_beam_slot=np.zeros(0, np.int32),
        beam_slot_i=new_slot[np.asarray(model.beam_slot_i)[beams]],
        beam_slot_j=new_slot[np.asarray(model.beam_slot_j)[beams]],
        beam_i=bi[beams].astype(np.int32), beam_j=bj[beams].astype(np.int32))
    return stored, beams
