"""Fragment statistics of one run at every strain, in one pass (MODEL.md §7).

Beams only ever break, so the fragments at strain ε are those of the network whose beams
with ``broken_at > ε`` are put back. Starting from the end of the run (every break done)
and adding the broken beams back in reverse order of breaking with a union–find gives
every fragment configuration of the run in O(B α(N)) — instead of one connected-
components search per strain.

While merging, the number of fragments K, the largest mass and Σ m² are updated in O(1).
Masses are quantised to integers (the total mass of the fragment polygons = 2^60 units,
i.e. 47 bits per polygon on an L = 80 layer, relative error < 1e-14) and summed exactly with Python
integers, so M1 = total − largest and M2 = Σ m² − largest² carry no cancellation error:
they are exactly 0 when one fragment is left, and agree with a fresh count to ~1e-14.

Example
-------
>>> h = FragmentHistory().compute("run.h5")                          # doctest: +SKIP
>>> stats = h.at(strain_grid(h.final_strain, 500))                   # doctest: +SKIP
>>> stats.M2_over_M1, h.onset_strain, h.critical_strain              # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .network import BeamNetwork, NotComputedError, RunLike, check_flag

__all__ = ["FragmentHistory", "FragmentStats"]

_QUANTUM_BITS = 60


@dataclass
class FragmentStats:
    """Fragment statistics of one run at S strains (arrays of shape (S,)).

    Masses are in units of m0, the mean polygon mass. ``fragments`` counts every
    fragment; ``M1``, ``M2`` leave the largest out; ``M2_over_M1`` is 0 where M1 = 0.
    """

    strain: np.ndarray           #: imposed strain
    n_broken: np.ndarray         #: int64, broken beams (all beams)
    broken_fraction: np.ndarray  #: n_b = n_broken / N_beams
    fragments: np.ndarray        #: int64, K, number of fragments
    largest: np.ndarray          #: mass of the largest fragment [m0]
    M1: np.ndarray               #: Σ' m [m0]
    M2: np.ndarray               #: Σ' m² [m0²]
    M2_over_M1: np.ndarray       #: M2 / M1 [m0], 0 where M1 = 0

    def __len__(self) -> int:
        return len(self.strain)

    def columns(self) -> dict[str, np.ndarray]:
        """The statistics as an ordered dict of columns (CSV order)."""
        order = ("strain", "broken_fraction", "n_broken", "fragments", "largest", "M1", "M2",
                 "M2_over_M1")
        return {k: getattr(self, k) for k in order}

    @classmethod
    def concatenate(cls, parts: list["FragmentStats"]) -> "FragmentStats":
        """Join several tables row-wise."""
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                      for f in fields(cls)})


class FragmentHistory:
    """Fragment statistics of one run at any strain, computed once for the whole run.

    Parameters
    ----------
    include_boundary : bool
        Count the fixed boundary polygons as fragment polygons (default: no, they are
        the wall).

    After :meth:`compute`: :meth:`at` (statistics at any strains), :meth:`events` (just
    after every breaking event), ``event_strains``, ``onset_strain`` (ε_k),
    ``critical_strain`` (ε_c, the first strain at which M2/M1 takes its maximum),
    ``max_M2_over_M1``, ``final_strain``, ``network``.
    """

    def __init__(self, include_boundary: bool = False) -> None:
        self.include_boundary = check_flag("include_boundary", include_boundary)
        self._net: BeamNetwork | None = None

    def __repr__(self) -> str:
        state = "not computed" if self._net is None else f"{self._net.path!r}, {len(self._event_strains)} events"
        return f"FragmentHistory(include_boundary={self.include_boundary}; {state})"

    # ---------------------------------------------------------------- compute
    def compute(self, run: RunLike) -> "FragmentHistory":
        """Build the whole fragment history of ``run``; returns self."""
        net = BeamNetwork.from_run(run)
        nodes = net.node_mask(self.include_boundary)
        idx = np.flatnonzero(nodes)
        compact = np.full(net.n_polygons, -1, dtype=np.int64)
        compact[idx] = np.arange(len(idx))
        m = net.polygon_mass[idx]
        total_g = float(m.sum())
        quantum = total_g / 2.0**_QUANTUM_BITS if total_g > 0 else 1.0   # [g]
        mint = np.rint(m / quantum).astype(np.int64)

        ba = net.beam_broken_at
        e = nodes[net.beam_i] & nodes[net.beam_j]
        ea, eb, eba = compact[net.beam_i[e]], compact[net.beam_j[e]], ba[e]
        never = ~np.isfinite(eba)
        broken = np.flatnonzero(~never)
        order = broken[np.argsort(-eba[broken], kind="stable")]   # last broken first

        # the end of the run: components of the never-broken beams
        n = len(idx)
        g = coo_matrix((np.ones(int(never.sum()), dtype=np.int8), (ea[never], eb[never])),
                       shape=(n, n)).tocsr()
        k0, lab0 = connected_components(g, directed=False) if n else (0, np.zeros(0, np.int64))
        comp = np.zeros(k0, dtype=np.int64)
        np.add.at(comp, lab0, mint)
        ks, bigs, m2s = _reverse_union(k0, comp.tolist(), np.bincount(lab0, minlength=k0).tolist(),
                                       lab0[ea[order]].tolist(), lab0[eb[order]].tolist())
        total_int = int(mint.sum())
        m0 = net.m0
        unit = quantum / m0
        self._net = net
        self._unit = unit
        self._ks = np.asarray(ks, dtype=np.int64)                     # (P+1,), P = len(order)
        bigs_a = np.asarray(bigs, dtype=np.int64)
        self._largest = bigs_a.astype(float) * unit
        self._M1 = (total_int - bigs_a).astype(float) * unit
        self._M2 = np.asarray(m2s, dtype=float) * unit * unit
        self._edge_strains_asc = np.sort(eba[broken])                 # (P,)
        fin = ba[np.isfinite(ba)]
        self._all_strains_asc = np.sort(fin)
        self._event_strains = np.unique(fin)
        ratio = self.events().M2_over_M1
        if len(ratio) and ratio.max() > 0:
            kmax = int(np.argmax(ratio))
            self._eps_c, self._max_ratio = float(self._event_strains[kmax]), float(ratio[kmax])
        else:
            self._eps_c, self._max_ratio = float("nan"), 0.0
        return self

    # ---------------------------------------------------------------- results
    def _need(self, name: str) -> BeamNetwork:
        if self._net is None:
            raise NotComputedError(f"FragmentHistory.{name} is not available before FragmentHistory.compute(run)")
        return self._net

    def at(self, strains, *, check: bool = True) -> FragmentStats:
        """Statistics at ``strains`` (a number or a 1-d array), vectorised.

        ``check`` refuses strains outside [0, final strain] with a
        :class:`~taichi_shrink.errors.ParameterError` naming the file.
        """
        net = self._need("at")
        s = net.check_strains(strains) if check else np.atleast_1d(np.asarray(strains, dtype=float))
        p = len(self._edge_strains_asc) - np.searchsorted(self._edge_strains_asc, s, side="right")
        nbr = np.searchsorted(self._all_strains_asc, s, side="right").astype(np.int64)
        m1, m2 = self._M1[p], self._M2[p]
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(m1 > 0, m2 / np.where(m1 > 0, m1, 1.0), 0.0)
        return FragmentStats(strain=s, n_broken=nbr,
                             broken_fraction=nbr / net.n_beams if net.n_beams else np.zeros(len(s)),
                             fragments=self._ks[p], largest=self._largest[p], M1=m1, M2=m2,
                             M2_over_M1=ratio)

    def events(self) -> FragmentStats:
        """Statistics just after each breaking event (each distinct ``broken_at``)."""
        self._need("events")
        return self.at(self._event_strains, check=False)

    @property
    def network(self) -> BeamNetwork:
        return self._need("network")

    @property
    def event_strains(self) -> np.ndarray:
        """(E,) the distinct strains at which beams broke, ascending."""
        self._need("event_strains")
        return self._event_strains

    @property
    def final_strain(self) -> float:
        return self._need("final_strain").final_strain

    @property
    def onset_strain(self) -> float:
        """ε_k, the strain of the first beam break (NaN if none broke)."""
        self._need("onset_strain")
        return float(self._event_strains[0]) if len(self._event_strains) else float("nan")

    @property
    def critical_strain(self) -> float:
        """ε_c, the first breaking event after which M2/M1 is largest (NaN if M2/M1 stays 0)."""
        self._need("critical_strain")
        return self._eps_c

    @property
    def max_M2_over_M1(self) -> float:
        """The largest M2/M1 reached during the run [m0]."""
        self._need("max_M2_over_M1")
        return self._max_ratio


def _reverse_union(k0: int, mass: list[int], size: list[int], a: list[int], b: list[int]
                   ) -> tuple[list[int], list[int], list[int]]:
    """Add edges (a[p], b[p]) one by one to ``k0`` components of integer ``mass``.

    Returns, for p = 0..P (P edges added), the number of components, the largest mass and
    Σ m² − largest², all exact integers. Union by size, path halving.
    """
    parent = list(range(k0))
    kcount = k0
    s2 = sum(x * x for x in mass)
    big = max(mass) if mass else 0
    bigsq = big * big
    out_k, out_big, out_m2 = [kcount], [big], [s2 - bigsq]
    append_k, append_big, append_m2 = out_k.append, out_big.append, out_m2.append
    for x, y in zip(a, b):
        while parent[x] != x:
            parent[x] = x = parent[parent[x]]
        while parent[y] != y:
            parent[y] = y = parent[parent[y]]
        if x != y:
            if size[x] < size[y]:
                x, y = y, x
            parent[y] = x
            size[x] += size[y]
            mx, my = mass[x], mass[y]
            mm = mx + my
            mass[x] = mm
            s2 += 2 * mx * my
            kcount -= 1
            if mm > big:
                big = mm
                bigsq = mm * mm
        append_k(kcount)
        append_big(big)
        append_m2(s2 - bigsq)
    return out_k, out_big, out_m2
