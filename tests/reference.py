"""A plain-numpy reference of the mechanics of MODEL.md §2–4, written from MODEL.md.

Nothing here is taken from ``taichi_shrink.engine``: it is the second implementation that
the Taichi kernels must agree with (STYLE.md, test tier 3). Only the raw geometry of a
:class:`taichi_shrink.lattice.Lattice` is read (vertices, shared edges, beam pairs); every
derived quantity (area, centroid, moment of inertia, beam constants, masses, damping rate,
contact stiffness) is recomputed here.

Conventions: ``q`` is (N, 3) = (u_x, u_y, phi) per polygon, forces are (F_x, F_y, M);
CGS units, layer thickness h = 1 cm.

Contents
--------
* :func:`shoelace` — area, centroid and polar moment of a polygon.
* :class:`RefLayer` — the static layer rebuilt from a lattice and parameters.
* :func:`beam_kinematics`, :func:`beam_forces` — corotational Timoshenko beam (§2).
* :func:`criterion` — breaking rule (§4).
* :func:`convex_intersection`, :func:`contact_forces` — polygon contacts (§3).
* :func:`polygon_forces` — beams + contacts + substrate + damping, per polygon.
* :func:`timoshenko_local_matrix`, :func:`beam_global_matrix`, :func:`stiffness_matrix`,
  :func:`shrinkage_load`, :func:`static_solve` — the linearised static problem.
* :func:`first_break_of_linear_field` — the static onset prediction.
* :func:`perturbed_state` — a reproducible random test state with cracks and overlaps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

H = 1.0  # layer thickness [cm]


# =============================================================== polygon geometry
def shoelace(verts: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Area, centroid and polar second moment of area about the centroid of a simple
    counter-clockwise polygon, by the triangle fan from vertex 0 (exact for polygons)."""
    v = np.asarray(verts, float)
    o = v[0]
    area = 0.0
    first = np.zeros(2)
    second = 0.0  # polar second moment about o
    for k in range(1, len(v) - 1):
        a, b = v[k] - o, v[k + 1] - o
        t = 0.5 * (a[0] * b[1] - a[1] * b[0])          # signed triangle (o, a, b)
        area += t
        first += t * (a + b) / 3.0
        # polar moment of triangle (0, a, b) about 0: t/6 (|a|^2 + |b|^2 + a.b)
        second += t / 6.0 * (a @ a + b @ b + a @ b)
    c = first / area
    return area, c + o, second - area * (c @ c)


# =============================================================== the static layer
def beam_constants(l0, S0, E, G):
    """MODEL §2: D_b, b, c, beta, d from l0, S0 (h = 1) and E, G."""
    inertia = H * S0**3 / 12.0
    b = l0 / (G * S0)
    c = l0**3 / (E * inertia)
    beta = 1.0 / (b + c / 12.0)
    d = beta * (b / c + 1.0 / 3.0)
    return {"I": inertia, "D_b": E * S0 / l0, "b": b, "c": c, "beta": beta, "d": d}


@dataclass
class RefLayer:
    """Everything the mechanics needs, recomputed from the raw lattice geometry."""

    r0: np.ndarray          # (N, 2) centroids
    area: np.ndarray        # (N,)
    mass: np.ndarray        # (N,)  rho h A
    J: np.ndarray           # (N,)  rho h J_area
    radius: np.ndarray      # (N,)  sqrt(A / pi)
    free: np.ndarray        # (N,) bool
    Ds: float
    gamma: float
    verts_rel: list         # per polygon (n_k, 2) vertices relative to the centroid, CCW
    bi: np.ndarray
    bj: np.ndarray
    d0: np.ndarray          # (B, 2)
    l0: np.ndarray
    S0: np.ndarray
    I: np.ndarray
    Db: np.ndarray
    beta: np.ndarray
    d: np.ndarray
    contact_k: np.ndarray   # (B,) Y / L_ij
    eps_th: np.ndarray
    theta_th: np.ndarray
    E: float
    G: float

    @property
    def n(self) -> int:
        return len(self.area)

    @property
    def nb(self) -> int:
        return len(self.bi)

    @classmethod
    def from_lattice(cls, lat, params, eps_th=None, theta_th=None) -> "RefLayer":
        N = lat.n_polygons
        area, r0, jarea, verts_rel = np.empty(N), np.empty((N, 2)), np.empty(N), []
        boundary = np.zeros(N, bool)
        for k in range(N):
            v = lat.polygon_verts[lat.polygon_vert_offset[k]:lat.polygon_vert_offset[k + 1]]
            area[k], r0[k], jarea[k] = shoelace(v)
            verts_rel.append(v - r0[k])
            # MODEL §1: a vertex on the sample perimeter makes the polygon fixed
            boundary[k] = np.any(np.isclose(v, 0.0, rtol=0, atol=1e-9 * lat.L)
                                 | np.isclose(v, lat.L, rtol=0, atol=1e-9 * lat.L))
        bi, bj = np.asarray(lat.beam_i, np.int64), np.asarray(lat.beam_j, np.int64)
        d0 = r0[bj] - r0[bi]
        l0 = np.hypot(d0[:, 0], d0[:, 1])
        e = lat.beam_edge[:, 1] - lat.beam_edge[:, 0]
        S0 = np.hypot(e[:, 0], e[:, 1]) * H
        c = beam_constants(l0, S0, params.E, params.G)
        mass = params.rho * H * area
        radius = np.sqrt(area / math.pi)
        B = len(bi)
        return cls(
            r0=r0, area=area, mass=mass, J=params.rho * H * jarea, radius=radius, free=~boundary,
            Ds=params.D_s, gamma=2.0 * params.zeta * math.sqrt(params.D_s / mass.mean()),
            verts_rel=verts_rel, bi=bi, bj=bj, d0=d0, l0=l0, S0=S0, I=c["I"], Db=c["D_b"],
            beta=c["beta"], d=c["d"], contact_k=params.Y * (1.0 / radius[bi] + 1.0 / radius[bj]),
            eps_th=np.full(B, params.eps_th) if eps_th is None else np.asarray(eps_th, float),
            theta_th=np.full(B, params.theta_th_rad) if theta_th is None else np.asarray(theta_th, float),
            E=params.E, G=params.G)


# =============================================================== beams (§2)
def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _rot(v, phi):
    c, s = np.cos(phi), np.sin(phi)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def beam_kinematics(layer: RefLayer, q: np.ndarray, eps):
    """Corotational kinematics of every beam: dict of n, t, ell, l, du_t, alpha, theta_i,
    theta_j. ``eps`` is the imposed strain (a scalar, or one value per beam)."""
    q = np.asarray(q, float)
    return _kinematics(layer, q[layer.bi], q[layer.bj], eps)


def _kinematics(layer: RefLayer, qi: np.ndarray, qj: np.ndarray, eps):
    """Kinematics from the (B, 3) states of the two ends of every beam."""
    d = layer.d0 + qj[:, :2] - qi[:, :2]
    ell = np.hypot(d[:, 0], d[:, 1])
    n = d / ell[:, None]
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)                 # z x n
    # chord rotation: angle of d minus angle of d0
    alpha = _wrap(np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(layer.d0[:, 1], layer.d0[:, 0]))
    # transverse relative displacement in the chord frame: (d - R(alpha) d0) . t  (= 0)
    du_t = np.einsum("bk,bk->b", d - _rot(layer.d0, alpha), t)
    return {"n": n, "t": t, "ell": ell, "l": layer.l0 * (1.0 - np.asarray(eps, float)), "du_t": du_t,
            "alpha": alpha, "theta_i": qi[:, 2] - alpha, "theta_j": qj[:, 2] - alpha}


def beam_forces(layer: RefLayer, q: np.ndarray, eps: float, intact=None) -> np.ndarray:
    """(B, 2, 3) force and torque of each intact beam on its ends i and j (MODEL §2)."""
    k = beam_kinematics(layer, q, eps)
    l, ti, tj, du = k["l"], k["theta_i"], k["theta_j"], k["du_t"]
    F_n = layer.Db * (k["ell"] - l)
    F_t = layer.beta * du - 0.5 * layer.beta * l * (ti + tj)
    M_i = 0.5 * layer.beta * l * (du - l * tj) + layer.d * l**2 * (tj - ti)
    M_j = 0.5 * layer.beta * l * (du - l * ti) + layer.d * l**2 * (ti - tj)
    f = F_n[:, None] * k["n"] + F_t[:, None] * k["t"]
    out = np.zeros((layer.nb, 2, 3))
    out[:, 0, :2], out[:, 0, 2] = f, M_i
    out[:, 1, :2], out[:, 1, 2] = -f, M_j
    if intact is not None:
        out[~np.asarray(intact, bool)] = 0.0
    return out


def criterion(layer: RefLayer, q: np.ndarray, eps, tension_only: bool = True) -> np.ndarray:
    """(B,) left-hand side of the breaking rule of MODEL §4:
    (eps_b / eps_th)^2 + max(|Theta^i|, |Theta^j|) / Theta_th, eps_b = (ell - l) / l."""
    return _criterion(beam_kinematics(layer, q, eps), layer, tension_only)


def _criterion(k: dict, layer: RefLayer, tension_only: bool) -> np.ndarray:
    eps_b = (k["ell"] - k["l"]) / k["l"]
    if tension_only:
        eps_b = np.maximum(eps_b, 0.0)
    theta = np.maximum(np.abs(k["theta_i"]), np.abs(k["theta_j"]))
    return (eps_b / layer.eps_th) ** 2 + theta / layer.theta_th


# =============================================================== contacts (§3)
def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _inside(p, poly, tol):
    """p in (or on) the convex CCW polygon."""
    m = len(poly)
    return all(_cross(poly[(k + 1) % m] - poly[k], p - poly[k]) >= -tol for k in range(m))


def boundary_crossings(P, Q, tol=1e-12):
    """Points where the boundaries of P and Q cross (closed segments, duplicates merged)."""
    pts = []
    for a0 in range(len(P)):
        p, r = P[a0], P[(a0 + 1) % len(P)] - P[a0]
        for b0 in range(len(Q)):
            s0, s = Q[b0], Q[(b0 + 1) % len(Q)] - Q[b0]
            den = _cross(r, s)
            if den == 0.0:
                continue
            tp = _cross(s0 - p, s) / den
            uq = _cross(s0 - p, r) / den
            if -1e-14 <= tp <= 1 + 1e-14 and -1e-14 <= uq <= 1 + 1e-14:
                x = p + tp * r
                if not any(np.hypot(*(x - y)) <= tol for y in pts):
                    pts.append(x)
    return pts


def convex_intersection(P, Q, tol=1e-12):
    """Intersection of two convex CCW polygons: (vertices CCW, boundary crossings).

    Not Sutherland–Hodgman: the intersection's vertices are the vertices of each polygon
    inside the other plus the boundary crossings, ordered by angle about their mean.
    """
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    cr = boundary_crossings(P, Q, tol)
    pts = list(cr)
    for v in P:
        if _inside(v, Q, tol):
            pts.append(v)
    for v in Q:
        if _inside(v, P, tol):
            pts.append(v)
    uniq = []
    for x in pts:
        if not any(np.hypot(*(x - y)) <= tol for y in uniq):
            uniq.append(x)
    if len(uniq) < 3:
        return np.zeros((0, 2)), cr
    U = np.array(uniq)
    m = U.mean(axis=0)
    order = np.argsort(np.arctan2(U[:, 1] - m[1], U[:, 0] - m[0]))
    return U[order], cr


def polygon_area(verts) -> float:
    if len(verts) < 3:
        return 0.0
    v = np.asarray(verts) - verts[0]
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def current_vertices(layer: RefLayer, q: np.ndarray, k: int) -> np.ndarray:
    c = layer.r0[k] + q[k, :2]
    return c + _rot(layer.verts_rel[k], q[k, 2])


def contact_force_pair(layer: RefLayer, q: np.ndarray, b: int, *, info: bool = False):
    """Force/torque (2, 3) of the contact of the polygons of beam b (MODEL §3).

    F = Y A_ov / L_ij with 1/L_ij = 1/R_i + 1/R_j, along the normal of the line through
    the two boundary crossings (pointing from i to j: the force on j), applied at the
    middle of that line. With ``info`` also returns (area, crossings, normal, point).
    """
    i, j = layer.bi[b], layer.bj[b]
    P, Q = current_vertices(layer, q, i), current_vertices(layer, q, j)
    ci, cj = layer.r0[i] + q[i, :2], layer.r0[j] + q[j, :2]
    X, cr = convex_intersection(P, Q)
    area = polygon_area(X)
    out = np.zeros((2, 3))
    normal = point = None
    if area > 0.0:
        if len(cr) >= 2:
            # two crossings expected; with more take the farthest pair (not specified by MODEL)
            best = max(((a, c) for a in range(len(cr)) for c in range(a + 1, len(cr))),
                       key=lambda ac: np.hypot(*(cr[ac[0]] - cr[ac[1]])))
            p1, p2 = cr[best[0]], cr[best[1]]
            line = (p2 - p1) / np.hypot(*(p2 - p1))
            normal = np.array([line[1], -line[0]])
            if normal @ (cj - ci) < 0:
                normal = -normal
            point = 0.5 * (p1 + p2)
        else:  # one polygon inside the other: MODEL is silent; push along the chord
            normal = (cj - ci) / np.hypot(*(cj - ci))
            point = X.mean(axis=0)
        F = layer.contact_k[b] * area * normal
        out[1, :2], out[1, 2] = F, _cross(point - cj, F)
        out[0, :2], out[0, 2] = -F, _cross(point - ci, -F)
    if info:
        return out, {"area": area, "crossings": cr, "normal": normal, "point": point}
    return out


def contact_forces(layer: RefLayer, q: np.ndarray, intact) -> np.ndarray:
    """(B, 2, 3) contact forces of all candidate pairs (neighbours whose beam is broken)."""
    out = np.zeros((layer.nb, 2, 3))
    for b in np.nonzero(~np.asarray(intact, bool))[0]:
        out[b] = contact_force_pair(layer, q, b)
    return out


# =============================================================== totals (§2–3)
def polygon_forces(layer: RefLayer, q, v, eps, intact=None, contacts=True) -> np.ndarray:
    """(N, 3) total force/torque on every polygon (fixed ones included): beams + contacts
    (MODEL §2–3) + substrate springs -D_s u + damping -gamma (m v, J omega).

    ``v`` is the (N, 3) velocity (v_x, v_y, omega); ``intact`` the (B,) beam flags."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    intact = np.ones(layer.nb, bool) if intact is None else np.asarray(intact, bool)
    per_beam = beam_forces(layer, q, eps, intact)
    if contacts:
        per_beam = per_beam + contact_forces(layer, q, intact)
    F = np.zeros((layer.n, 3))
    np.add.at(F, layer.bi, per_beam[:, 0])
    np.add.at(F, layer.bj, per_beam[:, 1])
    F[:, :2] -= layer.Ds * q[:, :2]                          # substrate springs
    F[:, :2] -= layer.gamma * layer.mass[:, None] * v[:, :2]  # damping
    F[:, 2] -= layer.gamma * layer.J * v[:, 2]
    return F


# =============================================================== linear statics
def timoshenko_local_matrix(E, G, S, I, l) -> np.ndarray:
    """Textbook stiffness matrix of a 2D Timoshenko frame element (shear area S),
    DOFs (u_i, v_i, theta_i, u_j, v_j, theta_j), x along the beam from i to j:
    axial EA/l; bending EI/((1+Phi) l^3) [12, 6l, (4+Phi)l^2, (2-Phi)l^2], Phi = 12EI/(G S l^2)."""
    Phi = 12.0 * E * I / (G * S * l * l)
    a = E * S / l
    k = E * I / ((1.0 + Phi) * l**3)
    K = np.zeros((6, 6))
    K[np.ix_([0, 3], [0, 3])] = a * np.array([[1, -1], [-1, 1]])
    K[np.ix_([1, 2, 4, 5], [1, 2, 4, 5])] = k * np.array([
        [12, 6 * l, -12, 6 * l],
        [6 * l, (4 + Phi) * l * l, -6 * l, (2 - Phi) * l * l],
        [-12, -6 * l, 12, -6 * l],
        [6 * l, (2 - Phi) * l * l, -6 * l, (4 + Phi) * l * l]])
    return K


def beam_global_matrix(E, G, S, I, d0) -> np.ndarray:
    """Element matrix in global (u_x, u_y, phi) DOFs for a beam with chord d0 = r_j - r_i."""
    l = float(np.hypot(*d0))
    c, s = d0[0] / l, d0[1] / l
    R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # global -> local
    T = np.zeros((6, 6))
    T[:3, :3] = R
    T[3:, 3:] = R
    return T.T @ timoshenko_local_matrix(E, G, S, I, l) @ T


def stiffness_matrix(layer: RefLayer, intact=None, substrate=True) -> sp.csr_matrix:
    """(3N, 3N) linearised stiffness of the intact network (+ substrate) at u = 0, eps = 0."""
    intact = np.ones(layer.nb, bool) if intact is None else np.asarray(intact, bool)
    rows, cols, vals = [], [], []
    for b in np.nonzero(intact)[0]:
        Ke = beam_global_matrix(layer.E, layer.G, layer.S0[b], layer.I[b], layer.d0[b])
        dof = np.r_[3 * layer.bi[b] + np.arange(3), 3 * layer.bj[b] + np.arange(3)]
        rows.append(np.repeat(dof, 6))
        cols.append(np.tile(dof, 6))
        vals.append(Ke.ravel())
    if substrate:
        tr = np.r_[3 * np.arange(layer.n), 3 * np.arange(layer.n) + 1]
        rows.append(tr)
        cols.append(tr)
        vals.append(np.full(len(tr), layer.Ds))
    n = 3 * layer.n
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def shrinkage_load(layer: RefLayer, intact=None) -> np.ndarray:
    """(N, 3) force per unit imposed strain at u = 0: each beam's natural length is
    l0 (1 - eps), so F_n = D_b l0 eps pulls i toward j and j toward i."""
    intact = np.ones(layer.nb, bool) if intact is None else np.asarray(intact, bool)
    n0 = layer.d0 / layer.l0[:, None]
    f = (layer.Db * layer.l0)[:, None] * n0 * intact[:, None]
    F = np.zeros((layer.n, 3))
    np.add.at(F[:, :2], layer.bi, f)
    np.add.at(F[:, :2], layer.bj, -f)
    return F


def stiffest_mode(layer: RefLayer, dense: bool = False) -> tuple[float, np.ndarray]:
    """The highest angular frequency omega_max [rad/s] of K v = omega^2 M v on the free
    polygons (K: :func:`stiffness_matrix`, M = diag(m, m, J)) and its mode, (N, 3) with
    zeros on the fixed polygons, M-normalised. ``dense``: numpy's eigh (small layers),
    else scipy's eigsh (the largest eigenvalue only)."""
    free = np.repeat(layer.free, 3)
    s = 1.0 / np.sqrt(np.stack([layer.mass, layer.mass, layer.J], 1).ravel()[free])
    K = stiffness_matrix(layer)[free][:, free]
    if dense:
        w2, vecs = np.linalg.eigh(s[:, None] * K.toarray() * s[None, :])
        w2, vec = w2[-1], vecs[:, -1]
    else:
        S = sp.diags(s)
        w2, vecs = spla.eigsh(S @ K @ S, k=1, which="LA")
        w2, vec = w2[0], vecs[:, 0]
    mode = np.zeros(3 * layer.n)
    mode[free] = s * vec
    return math.sqrt(w2), mode.reshape(-1, 3)


def static_solve(layer: RefLayer, load: np.ndarray, intact=None) -> np.ndarray:
    """Displacements (N, 3) of K u = load on the free polygons (boundary fixed at 0)."""
    K = stiffness_matrix(layer, intact)
    free = np.repeat(layer.free, 3)
    u = np.zeros(3 * layer.n)
    u[free] = spla.spsolve(K[free][:, free].tocsc(), np.asarray(load).ravel()[free])
    return u.reshape(-1, 3)


def first_break_of_linear_field(layer: RefLayer, u1: np.ndarray, eps_max: float = 0.1,
                                n_grid: int = 2000, tension_only: bool = True) -> np.ndarray:
    """Per beam, the smallest strain at which the exact criterion of the linear field
    q = eps u1 (with l = l0 (1 - eps)) reaches 1: a grid scan, then bisection to
    machine precision; inf where it does not happen below eps_max."""
    u1 = np.asarray(u1, float)
    ui, uj = u1[layer.bi], u1[layer.bj]

    def crit(e):  # e: scalar or (B,)
        e = np.asarray(e, float)
        s = e[:, None] if e.ndim else e
        return _criterion(_kinematics(layer, s * ui, s * uj, e), layer, tension_only)

    grid = np.linspace(0.0, eps_max, n_grid + 1)
    above = np.array([crit(e) >= 1.0 for e in grid])       # (G, B)
    hit = above.any(axis=0)
    g = np.argmax(above, axis=0)
    lo = grid[np.maximum(g - 1, 0)]
    hi = grid[g]
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        up = crit(mid) >= 1.0
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    return np.where(hit, hi, np.inf)


# =============================================================== test states
def perturbed_state(layer: RefLayer, rng: np.random.Generator, amp: float = 1e-3,
                    vel: float = 1e-5, n_open: int = 6, n_overlap: int = 6,
                    push: float = 0.02):
    """A random small deformation of a layer, with cracks and overlapping contacts.

    Free polygons get displacements and rotations uniform in +-amp and q1 = v dt in
    +-vel; boundary polygons stay at rest. n_open + n_overlap beams between free polygons
    (no polygon in two of them) are broken; the first n_open are opened (j moved away from
    i by push/2 along the chord), the others pushed into overlap (j moved toward i by push).
    Returns (q0, q1, intact, overlapping beam indices, open beam indices).
    """
    N = layer.n
    q0 = rng.uniform(-amp, amp, (N, 3)) * layer.free[:, None]
    q1 = rng.uniform(-vel, vel, (N, 3)) * layer.free[:, None]
    intact = np.ones(layer.nb, bool)
    used = np.zeros(N, bool)
    chosen = []
    for b in rng.permutation(layer.nb):
        i, j = layer.bi[b], layer.bj[b]
        if layer.free[i] and layer.free[j] and not used[i] and not used[j]:
            # also keep the other neighbours of the pair out, so overlaps stay pairwise
            chosen.append(b)
            used[[i, j]] = True
            for bb in np.nonzero((layer.bi == i) | (layer.bj == i) | (layer.bi == j) | (layer.bj == j))[0]:
                used[[layer.bi[bb], layer.bj[bb]]] = True
        if len(chosen) == n_open + n_overlap:
            break
    chosen = np.array(chosen)
    intact[chosen] = False
    n0 = layer.d0 / layer.l0[:, None]
    opened, overlapped = chosen[:n_open], chosen[n_open:]
    for b in opened:
        q0[layer.bj[b], :2] += 0.5 * push * n0[b]
    for b in overlapped:
        q0[layer.bj[b], :2] -= push * n0[b]
    return q0, q1, intact, overlapped, opened


# =============================================================== a full numpy time step
GEAR_C = (3.0 / 16.0, 251.0 / 360.0, 1.0, 11.0 / 18.0, 1.0 / 6.0, 1.0 / 60.0)


def benchmark_step(lat, params, q0, intact, eps, n_steps: int) -> float:
    """Seconds per full time step (Gear predictor, beam + contact forces, substrate,
    damping, corrector, breaking) of this plain vectorized numpy implementation, on the
    state ``q0`` (N, 3) with beam flags ``intact``, at constant strain ``eps``.
    Used by ``taichi-shrink bench --baseline`` as the reference speed."""
    import time

    layer = RefLayer.from_lattice(lat, params)
    nv = max(len(v) for v in layer.verts_rel)
    rel = np.full((layer.n, nv, 2), np.nan)
    for k, v in enumerate(layer.verts_rel):
        rel[k, :len(v)] = v

    def contacts(q, intact):
        """Vectorized separating-axis rejection along the chord, exact pairs only where needed."""
        out = np.zeros((layer.nb, 2, 3))
        cand = np.nonzero(~intact)[0]
        if cand.size == 0:
            return out
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        x = layer.r0[:, None, 0] + q[:, None, 0] + c[:, None] * rel[..., 0] - s[:, None] * rel[..., 1]
        y = layer.r0[:, None, 1] + q[:, None, 1] + s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]
        i, j = layer.bi[cand], layer.bj[cand]
        ax = layer.r0[j] + q[j, :2] - layer.r0[i] - q[i, :2]
        ax /= np.hypot(ax[:, 0], ax[:, 1])[:, None]
        pi = np.nanmax(x[i] * ax[:, None, 0] + y[i] * ax[:, None, 1], axis=1)
        pj = np.nanmin(x[j] * ax[:, None, 0] + y[j] * ax[:, None, 1], axis=1)
        for b in cand[pi > pj]:
            out[b] = contact_force_pair(layer, q, b)
        return out

    def forces(q, v, eps, intact):
        per_beam = beam_forces(layer, q, eps, intact) + contacts(q, intact)
        F = np.zeros((layer.n, 3))
        np.add.at(F, layer.bi, per_beam[:, 0])
        np.add.at(F, layer.bj, per_beam[:, 1])
        F[:, :2] -= layer.Ds * q[:, :2]
        F[:, :2] -= layer.gamma * layer.mass[:, None] * v[:, :2]
        F[:, 2] -= layer.gamma * layer.J * v[:, 2]
        return F

    dt = params.dt
    r = [np.array(q0, float)] + [np.zeros_like(q0) for _ in range(5)]
    intact = np.asarray(intact, bool).copy()
    inv_m = np.stack([1 / layer.mass, 1 / layer.mass, 1 / layer.J], axis=1)
    free = layer.free[:, None]
    t0 = time.perf_counter()
    for _ in range(n_steps):
        r0, r1, r2, r3, r4, r5 = r
        p = [r0 + r1 + r2 + r3 + r4 + r5, r1 + 2 * r2 + 3 * r3 + 4 * r4 + 5 * r5,
             r2 + 3 * r3 + 6 * r4 + 10 * r5, r3 + 4 * r4 + 10 * r5, r4 + 5 * r5, r5]
        F = forces(p[0], p[1] / dt, eps, intact)
        corr = F * inv_m * (dt * dt / 2) - p[2]
        r = [np.where(free, pk + c * corr, rk) for pk, c, rk in zip(p, GEAR_C, r)]
        crit = criterion(layer, r[0], eps, params.tension_only)
        intact &= ~(crit >= 1.0)
    return (time.perf_counter() - t0) / n_steps


# ======================================================= a lean numpy rotational-bond step
class BondStep:
    """The time step of :func:`benchmark_step` without contacts, written as lean vectorized
    numpy: each beam's kinematics once per state (one ``arctan2`` of the chord against its
    rest direction, no transverse term, which is zero in the chord frame), the forces
    gathered per polygon with ``np.bincount``, the Gear predictor as one product with the
    Pascal matrix. A plain vectorized rotational-bond step: the baseline a
    general-purpose numpy code gives, for ``taichi-shrink bench --baseline``; tested
    against :func:`polygon_forces` (contacts off), the Gear corrector and
    :func:`criterion` step by step.

    State: ``r`` (6, N, 3) scaled Gear derivatives (r[k] = dt^k q^(k) / k!), ``intact`` (B,).
    """

    PASCAL = np.array([[math.comb(j, i) for j in range(6)] for i in range(6)], float)

    def __init__(self, lat, params, q0, intact):
        layer = RefLayer.from_lattice(lat, params)
        self.n, self.dt = layer.n, params.dt
        self.bi, self.bj = layer.bi, layer.bj
        self.d0x, self.d0y = layer.d0[:, 0].copy(), layer.d0[:, 1].copy()
        self.l0, self.Db, self.beta, self.dd = layer.l0, layer.Db, layer.beta, layer.d
        self.inv_eth2, self.inv_tth = 1.0 / layer.eps_th ** 2, 1.0 / layer.theta_th
        self.tension_only = params.tension_only
        self.Ds = layer.Ds
        self.damp = np.stack([layer.gamma * layer.mass] * 2 + [layer.gamma * layer.J], axis=1)
        self.kick = np.stack([1 / layer.mass] * 2 + [1 / layer.J], axis=1) * (self.dt * self.dt / 2)
        self.free = layer.free[:, None].astype(float)
        self.gear = np.array(GEAR_C)[:, None, None]
        self.r = np.zeros((6, self.n, 3))
        self.r[0] = q0
        self.intact = np.asarray(intact, bool).copy()

    def _kinematics(self, q, eps):
        dx = self.d0x + q[self.bj, 0] - q[self.bi, 0]
        dy = self.d0y + q[self.bj, 1] - q[self.bi, 1]
        ell = np.sqrt(dx * dx + dy * dy)
        alpha = np.arctan2(self.d0x * dy - self.d0y * dx, self.d0x * dx + self.d0y * dy)
        return dx, dy, ell, self.l0 * (1.0 - eps), q[self.bi, 2] - alpha, q[self.bj, 2] - alpha

    def forces(self, q, v, eps):
        """(N, 3) force and torque on every polygon at state q, velocity v [per second]."""
        dx, dy, ell, l, ti, tj = self._kinematics(q, eps)
        on = self.intact.astype(float)
        fn = self.Db * (ell - l) * on / ell              # F_n / ell: times d gives F_n n
        ft = -0.5 * self.beta * l * (ti + tj) * on / ell  # F_t / ell: times z x d gives F_t t
        fx, fy = fn * dx - ft * dy, fn * dy + ft * dx
        hl = 0.5 * self.beta * l * l
        dl = self.dd * l * l
        mi, mj = (-hl * tj + dl * (tj - ti)) * on, (-hl * ti + dl * (ti - tj)) * on
        n = self.n
        F = np.empty((n, 3))
        F[:, 0] = np.bincount(self.bi, fx, n) - np.bincount(self.bj, fx, n)
        F[:, 1] = np.bincount(self.bi, fy, n) - np.bincount(self.bj, fy, n)
        F[:, 2] = np.bincount(self.bi, mi, n) + np.bincount(self.bj, mj, n)
        F[:, :2] -= self.Ds * q[:, :2]
        F -= self.damp * v
        return F

    def step(self, eps):
        p = np.tensordot(self.PASCAL, self.r, 1)         # the Gear predictor
        F = self.forces(p[0], p[1] / self.dt, eps)
        corr = (F * self.kick - p[2]) * self.free
        self.r = p + self.gear * corr
        _, _, ell, l, ti, tj = self._kinematics(self.r[0], eps)
        e = (ell - l) / l
        if self.tension_only:
            e = np.maximum(e, 0.0)
        crit = e * e * self.inv_eth2 + np.maximum(np.abs(ti), np.abs(tj)) * self.inv_tth
        self.intact &= ~(crit >= 1.0)


def bonds_benchmark_step(lat, params, q0, intact, eps, n_steps: int) -> float:
    """Seconds per time step of :class:`BondStep` (the full step without contacts) on the
    state ``q0`` (N, 3) with beam flags ``intact``, at constant strain ``eps``."""
    import time

    s = BondStep(lat, params, q0, intact)
    s.step(eps)                                          # first calls
    t0 = time.perf_counter()
    for _ in range(n_steps):
        s.step(eps)
    return (time.perf_counter() - t0) / n_steps
