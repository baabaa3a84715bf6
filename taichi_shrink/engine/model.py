"""The static layer of a (batched) simulation, assembled in numpy.

A batch of samples is one system: the disjoint union of the samples' polygons and
beams, with a sample index on each. A batch of one is the same thing with one sample.
:class:`Model` holds only what never changes during a run (geometry, masses, beam
constants, thresholds); :class:`taichi_shrink.engine.Engine` copies it to Taichi fields
once and adds the evolving state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..lattice import Lattice
from ..params import Params
from .physics import MAX_VERTS

__all__ = ["Model", "SampleSpec", "assemble", "BATCH_SHARED"]

#: parameters that every sample of a batch must share (loading and numerics)
BATCH_SHARED = ("protocol", "strain_rate", "elastic_speedup", "elastic_below", "until", "relax_step", "relax_tol", "relax_max_steps",
                "dt", "integrator", "precision", "record_every", "check_every", "tension_only",
                "contacts", "arch", "threads", "max_displacement")


@dataclass
class SampleSpec:
    """One sample: its parameters, lattice and per-beam thresholds (eps_th, Theta_th [rad])."""

    params: Params
    lattice: Lattice
    eps_th: np.ndarray
    theta_th: np.ndarray


@dataclass
class Model:
    """Flat arrays of the whole batch (N polygons, B beams, S samples), CGS units."""

    n_samples: int
    polygon_sample: np.ndarray   #: (N,) i32 sample index
    polygon_r0: np.ndarray       #: (N, 2) initial centroid [cm]
    polygon_mass: np.ndarray     #: (N,) m = rho h A [g]
    polygon_inertia: np.ndarray  #: (N,) J about the centroid [g cm^2]
    polygon_free: np.ndarray     #: (N,) i32, 0 for fixed boundary polygons
    polygon_Ds: np.ndarray       #: (N,) substrate spring constant [dyn/cm]
    polygon_gamma: np.ndarray    #: (N,) damping rate gamma [1/s]
    polygon_vert_offset: np.ndarray  #: (N+1,) i32
    polygon_vert_rel: np.ndarray     #: (V, 2) vertices relative to the centroid [cm]
    polygon_beam_offset: np.ndarray  #: (N+1,) i32, CSR of the beams at each polygon
    polygon_beam_slot: np.ndarray    #: (2B,) i32, 2*beam + side (0: polygon is i, 1: j), by beam
    beam_slot_i: np.ndarray          #: (B,) i32, position of (beam, i) in polygon_beam_slot
    beam_slot_j: np.ndarray          #: (B,) i32, position of (beam, j) in polygon_beam_slot
    beam_sample: np.ndarray      #: (B,) i32
    beam_i: np.ndarray           #: (B,) i32 global polygon index
    beam_j: np.ndarray           #: (B,) i32
    beam_d0: np.ndarray          #: (B, 2) r_j^0 - r_i^0 [cm]
    beam_l0: np.ndarray          #: (B,) [cm]
    beam_Db: np.ndarray          #: (B,) axial stiffness E S0 / l0 [dyn/cm]
    beam_beta: np.ndarray        #: (B,) shear stiffness [dyn/cm]
    beam_d: np.ndarray           #: (B,) flexural constant d [dyn/cm]
    beam_inv_eps_th2: np.ndarray  #: (B,) 1 / eps_th^2
    beam_inv_theta_th: np.ndarray  #: (B,) 1 / Theta_th [1/rad]
    beam_contact_k: np.ndarray   #: (B,) Y / L_ij = Y (1/R_i + 1/R_j) [dyn/cm^3]
    beam_gap_axis: np.ndarray    #: (B, 2) unit normal of the initial shared edge, from i to j
    beam_gap0: np.ndarray        #: (B,) max_i(v . axis) - min_j(v . axis) at rest [cm] (0: touching)
    beam_gap_arm: np.ndarray     #: (B, 2) largest vertex distance from the centroid of i, of j [cm]
    beam_edge_i: np.ndarray      #: (B,) i32, k such that i's edge from vertex k to k+1 is the shared edge
    beam_edge_j: np.ndarray      #: (B,) i32, k such that j's edge from vertex k to k+1 is the shared edge
    beam_gap_turn: np.ndarray    #: (B, 4) (z x v) . axis of the shared edge's ends v about i (2), about j (2) [cm]
    beam_gap_margin: np.ndarray  #: (B, 2) how far i's other vertices stay behind the edge along axis, j's ahead [cm]
    polygon_offset: np.ndarray   #: (S+1,) first polygon of each sample
    beam_offset: np.ndarray      #: (S+1,) first beam of each sample

    @property
    def n_polygons(self) -> int:
        return len(self.polygon_mass)

    @property
    def n_beams(self) -> int:
        return len(self.beam_i)

    def omega_max(self) -> float:
        """Upper bound of the highest angular frequency [rad/s] (Gershgorin on the
        diagonal-scaled stiffness), 1.6-1.8 times the stiffest mode's frequency omega on
        random lattices (tests/test_gear_corrector.py). The Gear integrator needs omega dt
        <~ 0.3 (its undamped step is unstable above ~0.31), so the time step should satisfy
        omega_max dt <~ 0.5 (:class:`~taichi_shrink.simulation.Simulation` warns above)."""
        kt = np.zeros(self.n_polygons)
        kr = np.zeros(self.n_polygons)
        for idx in (self.beam_i, self.beam_j):
            np.add.at(kt, idx, 2.0 * (self.beam_Db + self.beam_beta))
            np.add.at(kr, idx, 2.0 * self.beam_d * self.beam_l0**2 + self.beam_beta * self.beam_l0**2)
        kt += self.polygon_Ds
        free = self.polygon_free.astype(bool)
        w2 = np.concatenate([kt[free] / self.polygon_mass[free], kr[free] / self.polygon_inertia[free]])
        return float(np.sqrt(w2.max())) if w2.size else 0.0


def _check_batch(samples: list[SampleSpec]) -> None:
    p0 = samples[0].params
    for s in samples[1:]:
        for name in BATCH_SHARED:
            if getattr(s.params, name) != getattr(p0, name):
                raise ParameterError(
                    f"parameter {name!r} differs within a batch ({getattr(p0, name)!r} vs "
                    f"{getattr(s.params, name)!r}); samples of one batch share: {', '.join(BATCH_SHARED)}")


def assemble(samples: list[SampleSpec]) -> Model:
    """Concatenate the samples into one :class:`Model`."""
    if not samples:
        raise ParameterError("a batch needs at least one sample")
    _check_batch(samples)
    parts: dict[str, list[np.ndarray]] = {}

    def put(name, arr):
        parts.setdefault(name, []).append(np.asarray(arr))

    n_off = [0]
    b_off = [0]
    v_off = 0
    for s_idx, spec in enumerate(samples):
        lat, p = spec.lattice, spec.params
        nv = np.diff(lat.polygon_vert_offset)
        if nv.max() > MAX_VERTS:
            raise ParameterError(f"a polygon has {nv.max()} vertices; at most {MAX_VERTS} are supported")
        n, b = lat.n_polygons, lat.n_beams
        base = n_off[-1]
        mass = p.rho * 1.0 * lat.polygon_area
        gamma = 2.0 * p.zeta * math.sqrt(p.D_s / mass.mean())
        put("polygon_sample", np.full(n, s_idx, np.int32))
        put("polygon_r0", lat.polygon_centroid)
        put("polygon_mass", mass)
        put("polygon_inertia", p.rho * 1.0 * lat.polygon_inertia_area)
        put("polygon_free", (~lat.polygon_boundary).astype(np.int32))
        put("polygon_Ds", np.full(n, p.D_s))
        put("polygon_gamma", np.full(n, gamma))
        owner = np.repeat(np.arange(n), nv)
        put("polygon_vert_rel", lat.polygon_verts - lat.polygon_centroid[owner])
        put("polygon_vert_offset", (lat.polygon_vert_offset[:-1] + v_off).astype(np.int32))
        v_off += len(lat.polygon_verts)
        c = lat.beam_constants(p.E, p.G)
        put("beam_sample", np.full(b, s_idx, np.int32))
        put("beam_i", (lat.beam_i + base).astype(np.int32))
        put("beam_j", (lat.beam_j + base).astype(np.int32))
        put("beam_d0", lat.polygon_centroid[lat.beam_j] - lat.polygon_centroid[lat.beam_i])
        put("beam_l0", c["l0"])
        put("beam_Db", c["D_b"])
        put("beam_beta", c["beta"])
        put("beam_d", c["d"])
        tiny = 1e-12
        put("beam_inv_eps_th2", 1.0 / np.maximum(spec.eps_th, tiny * p.eps_th) ** 2)
        put("beam_inv_theta_th", 1.0 / np.maximum(spec.theta_th, tiny * p.theta_th_rad))
        put("beam_contact_k", p.Y * (1.0 / lat.polygon_radius[lat.beam_i] + 1.0 / lat.polygon_radius[lat.beam_j]))
        # a cheap, rigorous separation test for contacts (see Engine.contact_force)
        e = lat.beam_edge[:, 1] - lat.beam_edge[:, 0]
        axis = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]
        axis *= np.sign(np.einsum("ij,ij->i", axis, lat.polygon_centroid[lat.beam_j]
                                  - lat.polygon_centroid[lat.beam_i]))[:, None]
        rel = np.full((n, MAX_VERTS, 2), np.nan)      # vertices about the centroid, NaN-padded
        slot = np.arange(len(lat.polygon_verts)) - lat.polygon_vert_offset[owner]
        rel[owner, slot] = lat.polygon_verts - lat.polygon_centroid[owner]
        arm = np.nanmax(np.hypot(rel[..., 0], rel[..., 1]), axis=1)
        bi_, bj_ = lat.beam_i, lat.beam_j
        hi = (np.nanmax(np.einsum("bkd,bd->bk", rel[bi_], axis), axis=1)
              + np.einsum("bd,bd->b", lat.polygon_centroid[bi_], axis))
        lo = (np.nanmin(np.einsum("bkd,bd->bk", rel[bj_], axis), axis=1)
              + np.einsum("bd,bd->b", lat.polygon_centroid[bj_], axis))
        put("beam_gap_axis", axis)
        put("beam_gap0", hi - lo)
        put("beam_gap_arm", np.stack([arm[lat.beam_i], arm[lat.beam_j]], axis=1))
        # the shared edge's two ends lead the reach of i along the axis and of j against
        # it: the turn of each end about each centroid, and the lead over the other vertices
        ends = lat.beam_edge                                               # (B, 2, 2)
        turn = []
        for c in (lat.polygon_centroid[bi_], lat.polygon_centroid[bj_]):
            v = ends - c[:, None, :]
            turn.append(-v[..., 1] * axis[:, None, 0] + v[..., 0] * axis[:, None, 1])
        put("beam_gap_turn", np.concatenate(turn, axis=1))
        margin, end_vertex = [], []
        for side, sign in ((bi_, 1.0), (bj_, -1.0)):
            proj = sign * np.einsum("bkd,bd->bk", rel[side], axis)        # NaN-padded
            pts = rel[side] + lat.polygon_centroid[side][:, None, :]
            at_end = np.zeros(proj.shape, bool)
            for e in range(2):
                at_end |= np.hypot(*np.moveaxis(pts - ends[:, e][:, None, :], -1, 0)) < 1e-9
            lead = np.nanmax(proj, axis=1)
            rest = np.where(at_end | np.isnan(proj), -np.inf, proj)
            margin.append(np.maximum(lead - rest.max(axis=1), 0.0))
            end_vertex.append(at_end)
        put("beam_gap_margin", np.stack(margin, axis=1))
        # the shared edge among i's and among j's edges: the one from an end of it to the other
        k = np.arange(MAX_VERTS)
        for name, side, at_end in (("beam_edge_i", bi_, end_vertex[0]), ("beam_edge_j", bj_, end_vertex[1])):
            nxt = np.where(k[None, :] + 1 < nv[side][:, None], k[None, :] + 1, 0)
            put(name, np.argmax(at_end & at_end[np.arange(b)[:, None], nxt], axis=1).astype(np.int32))
        n_off.append(base + n)
        b_off.append(b_off[-1] + b)

    cat = {k: np.concatenate(v) for k, v in parts.items()}
    N, B = n_off[-1], b_off[-1]
    vert_offset = np.append(cat["polygon_vert_offset"], v_off).astype(np.int32)
    # incidence lists: every polygon gathers its beams in increasing beam order
    poly = np.concatenate([cat["beam_i"], cat["beam_j"]])
    slot = np.concatenate([2 * np.arange(B), 2 * np.arange(B) + 1]).astype(np.int32)
    order = np.lexsort((slot, poly))
    counts = np.bincount(poly, minlength=N)
    beam_offset_csr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    pos = np.empty(2 * B, np.int32)
    pos[slot[order]] = np.arange(2 * B, dtype=np.int32)   # slot value 2b+side -> its position
    return Model(
        n_samples=len(samples),
        polygon_sample=cat["polygon_sample"], polygon_r0=cat["polygon_r0"],
        polygon_mass=cat["polygon_mass"], polygon_inertia=cat["polygon_inertia"],
        polygon_free=cat["polygon_free"], polygon_Ds=cat["polygon_Ds"],
        polygon_gamma=cat["polygon_gamma"], polygon_vert_offset=vert_offset,
        polygon_vert_rel=cat["polygon_vert_rel"], polygon_beam_offset=beam_offset_csr,
        polygon_beam_slot=slot[order], beam_slot_i=pos[0::2], beam_slot_j=pos[1::2],
        beam_sample=cat["beam_sample"],
        beam_i=cat["beam_i"], beam_j=cat["beam_j"], beam_d0=cat["beam_d0"],
        beam_l0=cat["beam_l0"], beam_Db=cat["beam_Db"], beam_beta=cat["beam_beta"],
        beam_d=cat["beam_d"], beam_inv_eps_th2=cat["beam_inv_eps_th2"],
        beam_inv_theta_th=cat["beam_inv_theta_th"], beam_contact_k=cat["beam_contact_k"],
        beam_gap_axis=cat["beam_gap_axis"], beam_gap0=cat["beam_gap0"], beam_gap_arm=cat["beam_gap_arm"],
        beam_edge_i=cat["beam_edge_i"], beam_edge_j=cat["beam_edge_j"], beam_gap_turn=cat["beam_gap_turn"],
        beam_gap_margin=cat["beam_gap_margin"],
        polygon_offset=np.array(n_off), beam_offset=np.array(b_off))
