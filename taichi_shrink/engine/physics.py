"""The mechanics of MODEL.md §2–4 as Taichi functions, one per equation group.

Every function works on one beam (or one pair of polygons) and returns values; the
kernels in :mod:`taichi_shrink.engine.engine` call them in parallel loops. Generalised
coordinates of a polygon are ``q = (u_x, u_y, phi)``: the displacement of its centroid
from r^0 [cm] and its rotation [rad]. Forces are returned as ``(F_x, F_y, M)`` [dyn, dyn cm].
"""


import taichi as ti

MAX_VERTS = 16          #: most vertices of one polygon (Voronoi cells here have <= 12)
MAX_CLIP = 2 * MAX_VERTS  #: most vertices of the intersection of two polygons
WINDOW = 4              #: vertices of a polygon's piece around an edge: the edge's ends and theirs


@ti.func
def cross2(a, b):
    return a[0] * b[1] - a[1] * b[0]


#: chord rotations |y/x| below this take the six-term series of :func:`chord_angle`
CHORD_SHORT = 0.05
#: and below this the ten-term one; libm's atan2 beyond
CHORD_LONG = 0.1


@ti.func
def _atan_series(z, terms: ti.template()):
    """atan z = z (1 - z^2/3 + z^4/5 - ...), its first ``terms`` terms by Horner's scheme."""
    z2 = z * z
    p = (-1.0) ** (terms - 1) / (2 * terms - 1)
    for k in ti.static(range(terms - 2, -1, -1)):
        p = (-1.0) ** k / (2 * k + 1) + z2 * p
    return z * p


@ti.func
def chord_angle(y, x):
    """atan2(y, x) for the chord rotation: with z = y/x, the odd Taylor series of atan z
    to z^11 where |z| < CHORD_SHORT (nearly every beam: a chord turns with its polygons,
    and these turn by a few hundredths of a radian; the first omitted term, z^13/13, is
    below 0.2 of the rounding of atan z there), to z^19 where |z| < CHORD_LONG (below
    1e-20 of it), libm's atan2 elsewhere. Every term costs a multiplication and an
    addition on every intact beam at every step (OPTIMISATION.md 86)."""
    r = 0.0
    if x > 0.0 and ti.abs(y) < CHORD_SHORT * x:
        r = _atan_series(y / x, 6)
    elif x > 0.0 and ti.abs(y) < CHORD_LONG * x:
        r = _atan_series(y / x, 10)
    else:
        r = ti.atan2(y, x)
    return r


@ti.func
def beam_kinematics(d0, qi, qj, l0, eps):
    """Corotational kinematics of a beam (MODEL §2).

    d0: initial chord r_j^0 - r_i^0 [cm]; qi, qj: (u_x, u_y, phi) of the two polygons.
    Returns the unit chord n, the current length ell = |r_j - r_i| [cm], the natural
    length l = l0 (1 - eps) [cm] and the bending angles Theta^i = phi_i - alpha,
    Theta^j = phi_j - alpha [rad], alpha being the chord rotation.
    """
    d = d0 + ti.Vector([qj[0] - qi[0], qj[1] - qi[1]])
    ell = d.norm()
    n = d / ell
    alpha = chord_angle(cross2(d0, d), d0.dot(d))
    l = l0 * (1.0 - eps)
    return n, ell, l, qi[2] - alpha, qj[2] - alpha


@ti.func
def timoshenko_beam(n, ell, l, theta_i, theta_j, D_b, beta, d):
    """Force and torque of an intact beam on its two polygons (MODEL §2).

    In the chord frame u_t^j - u_t^i = 0, so
      F_n = D_b (ell - l)                       along n (a stretched beam pulls i to j)
      F_t = -(beta l / 2) (Theta^i + Theta^j)   along t = z x n
      M^i = -(beta l / 2) l Theta^j + d l^2 (Theta^j - Theta^i)
      M^j = -(beta l / 2) l Theta^i + d l^2 (Theta^i - Theta^j)
    The force on j is the opposite of the force on i.
    Returns (f_i, f_j) as 3-vectors (F_x, F_y, M).
    """
    t = ti.Vector([-n[1], n[0]])
    f_n = D_b * (ell - l)
    f_t = -(beta * l / 2.0) * (theta_i + theta_j)
    m_i = -(beta * l / 2.0) * l * theta_j + d * l * l * (theta_j - theta_i)
    m_j = -(beta * l / 2.0) * l * theta_i + d * l * l * (theta_i - theta_j)
    f = f_n * n + f_t * t
    return ti.Vector([f[0], f[1], m_i]), ti.Vector([-f[0], -f[1], m_j])


@ti.func
def breaking_criterion(ell, l, theta_i, theta_j, inv_eps_th2, inv_theta_th, tension_only: ti.template()):
    """Left-hand side of the breaking rule (MODEL §4):
    (eps_b / eps_th)^2 + max(|Theta^i|, |Theta^j|) / Theta_th, with eps_b = (ell - l) / l;
    with ``tension_only`` a compressed beam counts eps_b = 0."""
    e = (ell - l) / l
    if ti.static(tension_only):
        e = ti.max(e, 0.0)
    return e * e * inv_eps_th2 + ti.max(ti.abs(theta_i), ti.abs(theta_j)) * inv_theta_th


#: an upper bound of pi / 2 in f32 and f64 (asin x <= (pi / 2) x on [0, 1])
HALF_PI_UP = 1.5707964


@ti.func
def check_allowance(ell, l, theta_i, theta_j, inv_eps_th2, inv_theta_th, arm, below, tension_only: ti.template(),
                    u: ti.template()):
    """How far an intact beam can surely be moved without its breaking criterion (MODEL
    §4) reaching ``below`` (1: the threshold) [cm]: an allowance W such that the criterion
    stays below ``below`` while

        S + D + arm (turn_i + turn_j) <= W,

    S [cm] the path its two polygons' centroids have travelled since (|du_i| + |du_j|
    summed over the steps), D = l0 (eps - eps_now) [cm] the shrinkage of its natural
    length, turn_i, turn_j [rad] the angles its polygons have turned through, ``arm``
    [cm] the length that weighs a turn. ell, l, theta_i, theta_j: its kinematics now
    (:func:`beam_kinematics`).

    The chord r_j - r_i moves by at most S, so ell - l grows by at most S + D <= W and
    eps_b <= (x + W) / (0.99 l), with x = max(ell - l, 0) (tension only; |ell - l|
    otherwise) and W <= l / 100; the chord turns by at most asin(S / ell) <= (pi / 2) W /
    ell, so |Theta| <= max|Theta| + W / arm + (pi / 2) W / ell. The criterion is then at
    most A (x + W)^2 + (max|Theta| + k W) / Theta_th, A = 1 / (0.99 l eps_th)^2,
    k = 1 / arm + (pi / 2) / ell: below ``below`` for W below the root W* of that
    quadratic. The allowance is W* / 2, which keeps the criterion at least g / 2 below it,
    g = below - A x^2 - max|Theta| / Theta_th; 0 where g is within a few tens of the unit
    roundoff ``u`` of the float type times the criterion's rounding scale (then every
    step is judged)."""
    a = inv_eps_th2 / (0.99 * l) ** 2
    x = ell - l
    if ti.static(tension_only):
        x = ti.max(x, 0.0)
    else:
        x = ti.abs(x)
    theta = ti.max(ti.abs(theta_i), ti.abs(theta_j))
    g = below - a * x * x - theta * inv_theta_th
    rounding = 64.0 * u * (ti.sqrt(inv_eps_th2) * (ell + l) / l + inv_theta_th * (1.0 + theta))
    w = 0.0
    if g > rounding:
        beta = 2.0 * a * x + inv_theta_th * (1.0 / arm + HALF_PI_UP / ell)
        w = ti.min(g / (beta + ti.sqrt(beta * beta + 4.0 * a * g)), 0.01 * l, 0.25 * ell)
    return w


#: turns [rad] below which :func:`turn_cos_sin` sums Taylor series instead of calling libm
SMALL_TURN = 0.125


@ti.func
def turn_cos_sin(phi):
    """(cos phi, sin phi) of a polygon's turn phi [rad].

    Below SMALL_TURN (nearly every turn: polygons turn by a few hundredths of a radian)
    the Taylor series to phi^10 and phi^11 by Horner's scheme, whose next terms,
    phi^12 / 12! and phi^13 / 13!, are below 3e-20 of cos and sin there (far below their
    rounding, 1.1e-16); libm's cos and sin elsewhere (OPTIMISATION.md 85)."""
    c = 0.0
    s = 0.0
    if ti.abs(phi) < SMALL_TURN:
        z = phi * phi
        c = 1.0 + z * (-1.0 / 2.0 + z * (1.0 / 24.0 + z * (-1.0 / 720.0 + z * (1.0 / 40320.0
                                                                               + z * (-1.0 / 3628800.0)))))
        s = phi * (1.0 + z * (-1.0 / 6.0 + z * (1.0 / 120.0 + z * (-1.0 / 5040.0 + z * (1.0 / 362880.0
                                                                                     + z * (-1.0 / 39916800.0))))))
    else:
        c = ti.cos(phi)
        s = ti.sin(phi)
    return c, s


@ti.func
def rotate(v, c, s):
    """v turned by the angle whose cosine and sine are c, s (:func:`turn_cos_sin`)."""
    return ti.Vector([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@ti.func
def _segment_cut(p, q, a, b):
    """Point where segment p-q crosses the line through a, b."""
    e = b - a
    sp = cross2(e, p - a)
    sq = cross2(e, q - a)
    return p + (sp / (sp - sq)) * (q - p)


@ti.func
def clip_overlap(P: ti.template(), n_p, Q: ti.template(), n_q, e0, p_cut, q_cut, buf: ti.template(),
                 lab: ti.template(), cap: ti.template()):
    """Intersection of two convex counter-clockwise pieces P, Q of two polygons
    (Sutherland–Hodgman), the points where their boundaries cross (the ends of the
    contact line), and whether the intersection is the whole polygons' (MODEL §3).

    P, Q: vertex matrices (rows x 2) with n_p, n_q vertices used; P is clipped by Q's
    edges in turn from edge e0 on (from vertex e0 to e0 + 1; any e0 gives the same
    intersection: the edge facing P first cuts P down to the overlap soonest). Returns
    (area [cm^2], centroid [cm], count, p1, p2, cut): the intersection's area (0 if
    disjoint) and centroid, its ``count`` vertices where the boundary of P meets the
    boundary of Q, the first one p1 and p2 the one farthest from it, and ``cut``.

    P's edge from its last vertex to vertex 0 is a cut through its polygon when
    ``p_cut`` is 1 (its boundary when 0), Q's edge ``q_cut`` is one through Q's polygon
    (-1: none); ``buf`` (2 cap x 2) and ``lab`` (2 cap) are its work space, passed by
    reference (``cap``, a compile-time int, bounds the intersection's vertex count). The
    pieces' intersection is the polygons' intersection when it is not empty and none of
    its edges lies on a cut: a convex set inside both polygons whose whole boundary lies
    on their boundaries is their intersection; ``cut`` is 1 when that does not hold (an
    edge on a cut, or nothing left). Whole polygons have no cut (p_cut 0, q_cut -1).

    Every vertex of the clipped polygon carries where the edge arriving at it lies: on
    P's boundary (-1), on P's cut (-2) or on the line of Q's edge e (e). A vertex whose
    arriving and leaving edges lie one on P and one on Q is a crossing of the two
    boundaries. A clipping edge with every vertex on its inner side leaves the polygon
    as it is and is skipped. The clipped polygon lives in one half of a two-part buffer
    and each clip writes the other half.
    """
    for k in range(n_p):
        buf[k, 0] = P[k, 0]
        buf[k, 1] = P[k, 1]
        lab[k] = -1
    if p_cut:
        lab[0] = -2
    m = n_p
    src = 0
    for t in range(n_q):
        if m > 0:
            e = e0 + t
            if e >= n_q:
                e -= n_q
            a = ti.Vector([Q[e, 0], Q[e, 1]])
            e1 = e + 1
            if e1 == n_q:
                e1 = 0
            b = ti.Vector([Q[e1, 0], Q[e1, 1]])
            ab = b - a
            inside = True
            for i in range(m):
                if cross2(ab, ti.Vector([buf[src + i, 0], buf[src + i, 1]]) - a) < 0.0:
                    inside = False
                    break
            if not inside:
                dst = cap - src
                mo = 0
                prev = ti.Vector([buf[src + m - 1, 0], buf[src + m - 1, 1]])
                pin = cross2(ab, prev - a) >= 0.0
                for i in range(m):
                    cur = ti.Vector([buf[src + i, 0], buf[src + i, 1]])
                    cin = cross2(ab, cur - a) >= 0.0
                    if cin:
                        if not pin and mo < cap:      # entering: along the clip line
                            x = _segment_cut(prev, cur, a, b)
                            buf[dst + mo, 0] = x[0]
                            buf[dst + mo, 1] = x[1]
                            lab[dst + mo] = e
                            mo += 1
                        if mo < cap:
                            buf[dst + mo, 0] = cur[0]
                            buf[dst + mo, 1] = cur[1]
                            lab[dst + mo] = lab[src + i]
                            mo += 1
                    elif pin and mo < cap:            # leaving: along prev -> cur
                        x = _segment_cut(prev, cur, a, b)
                        buf[dst + mo, 0] = x[0]
                        buf[dst + mo, 1] = x[1]
                        lab[dst + mo] = lab[src + i]
                        mo += 1
                    prev = cur
                    pin = cin
                src = dst
                m = mo
    area = 0.0
    cx = 0.0
    cy = 0.0
    count = 0
    cut = 1
    p1 = ti.Vector([0.0, 0.0])
    p2 = ti.Vector([0.0, 0.0])
    if m >= 3:
        ox, oy = buf[src, 0], buf[src, 1]
        best = -1.0
        cut = 0
        for k in range(m):
            k1 = k + 1
            if k1 == m:
                k1 = 0
            x0, y0 = buf[src + k, 0] - ox, buf[src + k, 1] - oy
            x1, y1 = buf[src + k1, 0] - ox, buf[src + k1, 1] - oy
            c = x0 * y1 - x1 * y0
            area += c
            cx += (x0 + x1) * c
            cy += (y0 + y1) * c
            if lab[src + k] == -2 or lab[src + k] == q_cut:
                cut = 1
            if (lab[src + k] < 0) != (lab[src + k1] < 0):      # P's boundary meets Q's at k
                x = ti.Vector([buf[src + k, 0], buf[src + k, 1]])
                if count == 0:
                    p1 = x
                else:
                    dist = (x - p1).norm_sqr()
                    if dist > best:
                        best = dist
                        p2 = x
                count += 1
        area *= 0.5
        if area > 0.0:
            cx = cx / (6.0 * area) + ox
            cy = cy / (6.0 * area) + oy
        else:
            area = 0.0
    return area, ti.Vector([cx, cy]), count, p1, p2, cut
