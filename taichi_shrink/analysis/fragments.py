"""Fragments of one run at one strain (MODEL.md §7), as a compute object.

A fragment is a connected cluster of free (non-boundary) polygons joined by beams still
intact at the strain asked for (``broken_at > strain`` or NaN). The fixed boundary
polygons are the wall and belong to no fragment; ``include_boundary=True`` makes them
ordinary nodes (MODEL §7 **choice** with its switch). A beam between a boundary polygon
and a free one is then ignored, since it joins no two fragment polygons.

Moments leave the largest fragment out (the prime of MODEL §7):
M_q = Σ' (m_k / m0)^q. With ties for the largest exactly one of the tied fragments is left
out (the one with the lowest label). When there is no fragment besides the largest,
M1 = M2 = 0 and M2/M1 is taken as 0 (**choice**: no small fragments yet; it keeps
M_av(ε) = ⟨M2/M1⟩ defined from ε = 0 on).

Example
-------
>>> f = Fragments().compute("run.h5", 0.04)           # doctest: +SKIP
>>> f.n_fragments, f.largest, f.M2_over_M1            # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import ParameterError
from .network import BeamNetwork, NotComputedError, RunLike, check_flag

__all__ = ["Fragments", "moments_without_largest", "fragment_labels"]


def fragment_labels(net: BeamNetwork, strain: float, include_boundary: bool = False
                    ) -> tuple[np.ndarray, int]:
    """Per polygon fragment label at ``strain`` and the number of fragments K.

    Labels run 0..K-1, numbered in the order of each fragment's lowest polygon index;
    polygons in no fragment (the wall) get -1. ``strain`` is not range-checked here.
    """
    nodes = net.node_mask(include_boundary)
    labels = np.full(net.n_polygons, -1, dtype=np.int64)
    idx = np.flatnonzero(nodes)
    if len(idx) == 0:
        return labels, 0
    compact = np.full(net.n_polygons, -1, dtype=np.int64)
    compact[idx] = np.arange(len(idx))
    intact = ~(net.beam_broken_at <= strain)          # NaN compares False: intact
    e = intact & nodes[net.beam_i] & nodes[net.beam_j]
    a, b = compact[net.beam_i[e]], compact[net.beam_j[e]]
    g = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(len(idx), len(idx))).tocsr()
    k, lab = connected_components(g, directed=False)
    # canonical numbering: by the lowest polygon index in each fragment
    first = np.full(k, len(idx), dtype=np.int64)
    np.minimum.at(first, lab, np.arange(len(idx)))
    rank = np.empty(k, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(k)
    labels[idx] = rank[lab]
    return labels, int(k)


def moments_without_largest(masses: np.ndarray) -> tuple[float, float, float, int]:
    """(largest, M1, M2, index of the largest) of fragment masses, the largest left out of M1, M2.

    With ties the first of the largest is left out; with no fragment all three are 0 and
    the index is -1.
    """
    m = np.asarray(masses, dtype=float)
    if len(m) == 0:
        return 0.0, 0.0, 0.0, -1
    k = int(np.argmax(m))
    rest = np.delete(m, k)
    return float(m[k]), float(rest.sum()), float((rest * rest).sum()), k


class Fragments:
    """Fragments of one run at one strain.

    Parameters
    ----------
    include_boundary : bool
        Count the fixed boundary polygons as fragment polygons (default: they are the
        wall and belong to no fragment).

    Results (properties, available after :meth:`compute`; masses without a unit suffix
    are in units of m0, the mean polygon mass):

    ``labels`` (N,) int64 fragment of each polygon, -1 for none; ``n_fragments`` K;
    ``masses_g`` (K,) [g]; ``masses`` (K,) [m0]; ``sizes`` (K,) polygons per fragment;
    ``largest`` [m0]; ``largest_label``; ``M1`` [m0]; ``M2`` [m0²]; ``M2_over_M1`` [m0];
    ``m0`` [g]; ``strain``; ``broken_fraction``; ``n_broken``; ``network``.
    """

    def __init__(self, include_boundary: bool = False) -> None:
        self.include_boundary = check_flag("include_boundary", include_boundary)
        self._res: dict | None = None

    def __repr__(self) -> str:
        state = "not computed" if self._res is None else (
            f"strain={self._res['strain']:g}, K={self._res['K']}")
        return f"Fragments(include_boundary={self.include_boundary}; {state})"

    def compute(self, run: RunLike, strain: float) -> "Fragments":
        """Find the fragments of ``run`` at imposed strain ``strain``; returns self.

        Raises :class:`~taichi_shrink.errors.ParameterError` (naming the file and the
        allowed range) if ``strain`` is outside [0, final strain], and
        :class:`~taichi_shrink.errors.InputFileError` for a bad run file.
        """
        if np.ndim(strain) != 0:
            raise ParameterError(f"parameter 'strain' = {strain!r} must be one number; "
                                 f"use FragmentHistory().compute(run).at(strains) for many")
        net = BeamNetwork.from_run(run)
        s = float(net.check_strains(strain)[0])
        labels, k = fragment_labels(net, s, self.include_boundary)
        inside = labels >= 0
        masses_g = np.bincount(labels[inside], weights=net.polygon_mass[inside], minlength=k)
        sizes = np.bincount(labels[inside], minlength=k)
        m0 = net.m0
        masses = masses_g / m0
        largest, m1, m2, kl = moments_without_largest(masses)
        n_broken = int(np.count_nonzero(net.beam_broken_at <= s))
        self._res = dict(net=net, strain=s, labels=labels, K=k, masses_g=masses_g, masses=masses,
                         sizes=sizes, m0=m0, largest=largest, M1=m1, M2=m2, kl=kl,
                         n_broken=n_broken)
        return self

    # ---------------------------------------------------------------- results
    def _get(self, key: str, name: str):
        if self._res is None:
            raise NotComputedError(f"Fragments.{name} is not available before Fragments.compute(run, strain)")
        return self._res[key]

    @property
    def network(self) -> BeamNetwork:
        """The run's :class:`BeamNetwork`."""
        return self._get("net", "network")

    @property
    def strain(self) -> float:
        """The imposed strain of the result."""
        return self._get("strain", "strain")

    @property
    def labels(self) -> np.ndarray:
        """(N,) int64: fragment label of each polygon (0..K-1 in order of the fragment's
        lowest polygon index), -1 for polygons in no fragment."""
        return self._get("labels", "labels")

    @property
    def n_fragments(self) -> int:
        """K, the number of fragments (every one, the largest included)."""
        return self._get("K", "n_fragments")

    @property
    def masses_g(self) -> np.ndarray:
        """(K,) fragment masses [g], indexed by label."""
        return self._get("masses_g", "masses_g")

    @property
    def masses(self) -> np.ndarray:
        """(K,) fragment masses in units of m0, indexed by label."""
        return self._get("masses", "masses")

    @property
    def sizes(self) -> np.ndarray:
        """(K,) number of polygons in each fragment."""
        return self._get("sizes", "sizes")

    @property
    def m0(self) -> float:
        """Mean polygon mass over all polygons [g]."""
        return self._get("m0", "m0")

    @property
    def largest(self) -> float:
        """Mass of the largest fragment [m0]; 0 if there is none."""
        return self._get("largest", "largest")

    @property
    def largest_label(self) -> int:
        """Label of the largest fragment (the lowest among ties); -1 if there is none."""
        return self._get("kl", "largest_label")

    @property
    def M1(self) -> float:
        """Σ' m_k over fragments, the largest left out [m0]."""
        return self._get("M1", "M1")

    @property
    def M2(self) -> float:
        """Σ' m_k² over fragments, the largest left out [m0²]."""
        return self._get("M2", "M2")

    @property
    def M2_over_M1(self) -> float:
        """M2 / M1 [m0]; 0 when M1 = 0 (no fragment besides the largest)."""
        m1 = self.M1
        return self.M2 / m1 if m1 > 0 else 0.0

    @property
    def n_broken(self) -> int:
        """Number of beams broken at this strain (all beams, the wall's included)."""
        return self._get("n_broken", "n_broken")

    @property
    def broken_fraction(self) -> float:
        """n_b = N_broken / N_beams at this strain."""
        nb = self.network.n_beams
        return self.n_broken / nb if nb else 0.0
