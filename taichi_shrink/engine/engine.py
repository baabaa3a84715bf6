"""Taichi fields and kernels of the time step (MODEL.md §2–5).

Static fields mirror :class:`~taichi_shrink.engine.model.Model`; the evolving state is

    q[k][p]          (K x N) vec3 scaled k-th time derivative of (u_x, u_y, phi) of polygon p:
                                  q[k] = x^(k) dt^k / k!  (Gear: K = 6; Verlet: K = 3)
    beam_intact      (B,)  i32    1 while the beam holds
    beam_broken_at   (B,)  f64    imposed strain at which it broke (NaN while intact)
    beam_broken_step (B,)  i32    time step at which it broke (-1 while intact)

Beam strains and bending angles are not kept: :meth:`Engine.sample` computes them from q
when a picture or a snapshot needs them.

One time step is the composition in :meth:`Engine.step`. Forces are first computed per
beam (both ends) and then gathered by each polygon over its beams in a fixed order, so
the sums do not depend on the number of threads.

:meth:`Engine.advance` runs chunks of steps either as that composition (one launch per
kernel per step: the straightforward path, and the one for CUDA) or in the *team kernel*
(:meth:`Engine._advance_team`, CPU): one launch for the whole chunk, the same per-element
functions in two passes per step, shared by a team of threads that wait for each other at
a spin barrier; for large layers (:meth:`Engine.wave_plan`) the *wavefront kernel*
(:meth:`Engine._advance_wave`), which sweeps several steps through the layer together;
for it the fields store the polygons and beams by levels (:mod:`.order`: a shorter lag),
while everything the engine reads in and gives out stays in the model's order, and each
step in flight keeps its beams' forces in a small ring (``Engine.slot_ring``).
The one-launch kernels skip the breaking check of a beam that surely holds: one that has
not travelled its allowance since it was last judged (:meth:`Engine.beam_step`,
:func:`~.physics.check_allowance`): they judge the beams near their thresholds at every
step, and every beam once per launch.
All give the same numbers bit for bit (tested).
"""


import logging
import time

import numpy as np
import taichi as ti

from ..runtime import real_dtype
from .layout import StaggeredFields
from .model import Model
from .order import level_order, reach, storage_model
from .physics import (MAX_CLIP, MAX_VERTS, WINDOW, beam_kinematics, breaking_criterion, clip_overlap,
                      check_allowance, cross2, rotate, timoshenko_beam, turn_cos_sin)

__all__ = ["Engine", "GEAR_CORRECTOR", "TEAM_MAX", "capacity", "wave_depth", "wave_min_bytes"]

log = logging.getLogger(__name__)

#: most threads of the team kernel
TEAM_MAX = 8
#: Taichi's CPU backend hands a parallel range-for out in blocks of at least 512
#: iterations: the team kernel's loop gives each thread its own block
TEAM_SPREAD = 512
#: the wavefront kernel: polygons of a block (128, with the layer stored by levels,
#: x1.05-1.07 over 64 at L = 320 and 256: benchmarks/OPTIMISATION.md 58)
WAVE_BLOCK = 128
#: and steps each team thread keeps a block for: the kernel sweeps
#: WAVE_STEPS_PER_THREAD x team steps through the layer together (:func:`wave_depth`; 8 on
#: 2 threads: x1.12 over 4 at L = 320, and 16 no faster: entry 47; 4 on 1 thread: x1.02
#: over 8 at L = 320 and 256 with 2 MiB of L2 per core: entry 62)
WAVE_STEPS_PER_THREAD = 4
#: but WAVE_SMALL_L2_STEPS per thread where a core's L2 cache is below WAVE_DEEP_L2
#: [bytes]: there one thread's band of four steps (~2,000 polygons, ~2.2 MB) is in the L3
#: cache anyway, and eight steps read the layer from memory half as often (x1.02-1.08 on
#: 1 thread at L = 104 to 320 with 512 KiB: entry 71; on 2 threads, with the slots in
#: a ring: entry 90)
WAVE_SMALL_L2_STEPS = 8
WAVE_DEEP_L2 = 2 << 20
#: a number: that many steps swept together whatever the team (probes); None: the above
WAVE_DEPTH: int | None = None
#: the fewest slots per row of the wavefront kernel's slot ring (:func:`ring_width`)
RING_MIN = 64
#: the wavefront kernel runs for layers whose fields take at least this many times the
#: L2 caches of the team's cores (:func:`wave_min_bytes`). Where it starts to beat the team
#: kernel depends on the CPU: with 2 MiB of L2 per core from L = 256 on two threads (at
#: L = 160 x0.87: OPTIMISATION.md 43, 47, 58), with 512 KiB from L = 104 on one thread
#: and L = 160 on two (x1.11 at L = 104, x0.92 at L = 80 on one; x1.17 at L = 160, x1.02
#: at 128 on two: 69, 70); 16 puts the switch between those sizes on both
WAVE_L2_FACTOR = 16
#: a core's L2 cache [bytes] where the machine does not say (Linux's sysfs does)
WAVE_L2_DEFAULT = 1 << 20
#: an engine's field bytes per polygon in f64 before the wavefront kernel's slot ring
#: (1,164 at L = 320, and 1,180 with the ring on two threads: `taichi-shrink bench`), for
#: :meth:`Engine.wave_plan` of a model without an engine
FIELD_BYTES_PER_POLYGON = 1164
#: spins a team thread waits at a barrier before it gives up (~tens of seconds)
TEAM_PATIENCE = 1 << 30
#: the team's launches of at least TEAM_WATCH_LAUNCH s are watched over windows of
#: TEAM_WATCH s of wall time: a team of T threads whose process got less than
#: TEAM_SHARE * T cores of CPU time in a window shares its cores with other work, and its
#: spinning threads then wait for each other (Engine._watch_team). Shorter launches are
#: not watched: a thread that wakes late at the start of a launch takes a visible share
#: of them (`taichi-shrink bench --L 20` reports 1.7 cores used by 2 threads, --L 80 2.0)
TEAM_WATCH = 2.0
TEAM_WATCH_LAUNCH = 0.1
TEAM_SHARE = 0.75


def _l2() -> int:
    """A core's L2 cache [bytes]: :func:`~taichi_shrink.runtime.l2_bytes`, else WAVE_L2_DEFAULT."""
    from ..runtime import l2_bytes
    return l2_bytes() or WAVE_L2_DEFAULT


def wave_depth(team: int) -> int:
    """Steps the wavefront kernel of a team of ``team`` threads sweeps through the layer
    together: WAVE_STEPS_PER_THREAD per thread, WAVE_SMALL_L2_STEPS where a core's
    L2 is below WAVE_DEEP_L2 (:func:`~taichi_shrink.runtime.l2_bytes`, else
    WAVE_L2_DEFAULT), or WAVE_DEPTH where it is set. The schedule changes no result."""
    if WAVE_DEPTH is not None:
        return int(WAVE_DEPTH)
    steps = WAVE_SMALL_L2_STEPS if _l2() < WAVE_DEEP_L2 else WAVE_STEPS_PER_THREAD
    return steps * max(1, int(team))


def wave_min_bytes(team: int) -> int:
    """The smallest field size [bytes] of a layer the wavefront kernel runs for with a team
    of ``team`` threads: WAVE_L2_FACTOR times the L2 caches of ``team`` cores
    (:func:`~taichi_shrink.runtime.l2_bytes`, else WAVE_L2_DEFAULT each)."""
    return int(WAVE_L2_FACTOR * max(1, int(team)) * _l2())


def ring_width(model: Model, lag: int) -> int:
    """Slots per row of the wavefront kernel's slot ring for a layer stored as ``model``
    with a lag of ``lag`` blocks: the smallest power of two at least the slots of any
    ``lag`` consecutive blocks of WAVE_BLOCK polygons, RING_MIN at least. While step m
    works on block c, its live slots (written by a beam, not yet gathered by the polygon)
    are those of blocks c ... c + lag - 1, so slot k and k % width never meet two live
    slots."""
    off = np.asarray(model.polygon_beam_offset, np.int64)
    ends = np.minimum(np.arange(0, model.n_polygons + WAVE_BLOCK, WAVE_BLOCK), model.n_polygons)
    so = off[ends]
    span = int(np.max(so[np.minimum(np.arange(len(so)) + lag, len(so) - 1)] - so)) if len(so) else 0
    return max(RING_MIN, 1 << max(span - 1, 0).bit_length())


def capacity(n: int) -> int:
    """Rounded-up length [elements] of an array of ``n`` beams or vertices: ``n`` itself
    below 32, else the smallest m 2**k >= n with 16 <= m < 32, at most 1/16 (6.25 %) more
    than n. Counts that differ by a few, as from seed to seed, mostly give the same
    capacity (not across a step of the ladder)."""
    n = max(int(n), 1)
    step = 1
    while n > 31 * step:
        step *= 2
    return -(-n // step) * step


#: Gear fifth-order corrector coefficients for velocity-dependent forces (Allen & Tildesley)
GEAR_CORRECTOR = (3.0 / 16.0, 251.0 / 360.0, 1.0, 11.0 / 18.0, 1.0 / 6.0, 1.0 / 60.0)


@ti.data_oriented
class Engine:
    """One batched system on the Taichi backend.

    Parameters
    ----------
    model : the static layer.
    dt : time step [s].
    integrator : "gear5" or "verlet".
    tension_only, contacts : the switches of MODEL §3–4 (fixed when kernels compile).
    serial : run chunks of steps in one launch (True: the team kernel, or the wavefront
        kernel where :meth:`wave_plan` says so) or each step as the named kernels of
        :meth:`step` (False); default: one launch per chunk on the CPU, the named
        kernels on CUDA.
    team : threads of the team (and wavefront) kernel; default the runtime's CPU
        threads, at most the cores (1 on CUDA). Results do not depend on it.
    storage : how the fields store the polygons and beams where the wavefront kernel runs:
        ``"levels"`` (:func:`~taichi_shrink.engine.order.level_order`, a shorter lag) or
        ``"model"`` (the model's order). Results do not depend on it.
    stagger : start every field's array at its own cache set
        (:class:`~taichi_shrink.engine.layout.StaggeredFields`); False lays them out back
        to back, for comparison. Results do not depend on it.
    """

    STORAGES = ("levels", "model")

    def __init__(self, model: Model, dt: float, integrator: str = "gear5",
                 tension_only: bool = True, contacts: bool = True, serial: bool | None = None,
                 team: int | None = None, storage: str = "levels", stagger: bool = True) -> None:
        if storage not in self.STORAGES:
            raise ValueError(f"parameter 'storage' = {storage!r} is not allowed; choose one of "
                             f"{', '.join(self.STORAGES)}")
        self.storage = storage
        real = real_dtype()
        #: the unit roundoff of the float type (:func:`~.physics.check_allowance`)
        self.roundoff = 2.0 ** -53 if real == ti.f64 else 2.0 ** -24
        #: True: every breaking check of the one-launch kernels evaluates the criterion,
        #: so that max_criterion is the largest criterion; False (the default): they skip
        #: the beams whose criterion surely stays below ``surely_below`` (:meth:`beam_step`),
        #: and max_criterion is the largest of those evaluated. Breaking is the same either
        #: way, bit for bit
        self.exact_criterion = False
        #: the criterion a skipped beam surely stays below: 1, the breaking threshold, or
        #: less (at most 1), so that max_criterion reaches it exactly when the largest
        #: criterion does (the fast-forward's elastic_below)
        self.surely_below = 1.0
        self.model = model
        self.dt = float(dt)
        self.inv_dt = 1.0 / self.dt
        self.half_dt2 = self.dt * self.dt / 2.0
        self.integrator = integrator
        self.tension_only = bool(tension_only)
        self.contacts = bool(contacts)
        self.order = 6 if integrator == "gear5" else 3
        N, B, S = model.n_polygons, model.n_beams, model.n_samples
        V = len(model.polygon_vert_rel)
        # the beam and vertex arrays are allocated at a rounded-up capacity, and the kernels
        # loop over the counts held in the field ``size``: Taichi compiles a kernel for the
        # shapes of the fields it touches, so layers of one size (whose beam and vertex
        # counts differ by a few from seed to seed) share their compiled kernels, in this
        # process and in Taichi's offline cache, instead of compiling anew for every seed
        Bc = capacity(B)
        # every array starts at its own cache set (engine/layout.py)
        self.layout = StaggeredFields(stagger)
        field = self.layout.field
        vec2, vec3 = ti.types.vector(2, real), ti.types.vector(3, real)
        # ---- static layer
        self.polygon_r0 = field(vec2, N)
        #: (N,) vec2 [s^2 / g, s^2 / (g cm^2)], dt^2 / (2 m) and dt^2 / (2 J): a force's
        #: and a torque's share of the Gear corrector's scaled second derivative
        self.polygon_kick = field(vec2, N)
        #: (N,) vec2 [g / s^2, g cm^2 / s^2], gamma m / dt and gamma J / dt: the damping
        #: force's and torque's factors of the scaled first derivative q[1] = v dt
        self.polygon_drag = field(vec2, N)
        self.polygon_free = field(ti.i32, N)
        self.polygon_sample = field(ti.i32, N)
        self.polygon_Ds = field(real, N)
        self.polygon_vert_offset = field(ti.i32, N + 1)
        self.polygon_vert_rel = field(vec2, capacity(V))
        self.polygon_beam_offset = field(ti.i32, N + 1)
        #: beams b with beam_i[b] == p are polygon_first_beam[p] ... polygon_first_beam[p+1]-1
        #: (beams are sorted by their first polygon, i < j): the wavefront kernel's blocks
        self.polygon_first_beam = field(ti.i32, N + 1)
        self.beam_i = field(ti.i32, Bc)
        self.beam_j = field(ti.i32, Bc)
        self.beam_sample = field(ti.i32, Bc)
        self.beam_d0 = field(vec2, Bc)
        self.beam_l0 = field(real, Bc)
        self.beam_Db = field(real, Bc)
        self.beam_beta = field(real, Bc)
        self.beam_d = field(real, Bc)
        self.beam_inv_eps_th2 = field(real, Bc)
        self.beam_inv_theta_th = field(real, Bc)
        self.beam_contact_k = field(real, Bc)
        self.beam_gap_axis = field(vec2, Bc)
        self.beam_gap0 = field(real, Bc)
        self.beam_gap_arm = field(vec2, Bc)
        self.beam_edge_i = field(ti.i32, Bc)
        self.beam_edge_j = field(ti.i32, Bc)
        self.beam_gap_turn = field(ti.types.vector(4, real), Bc)
        self.beam_gap_margin = field(vec2, Bc)
        # ---- evolving state
        self.q = [field(vec3, N) for _ in range(self.order)]
        self.polygon_force = field(vec3, N)        #: (F_x, F_y, M) [dyn, dyn cm]
        #: force/torque of each beam (or contact) on its two polygons, stored in the
        #: polygons' gather order: polygon p sums slot_force[polygon_beam_offset[p]:...+1]]
        self.slot_force = field(vec3, 2 * Bc)
        self.beam_slot_i = field(ti.i32, Bc)   #: where the force on i goes
        self.beam_slot_j = field(ti.i32, Bc)   #: where the force on j goes
        self.beam_intact = field(ti.i32, Bc)
        self.beam_broken_at = field(ti.f64, Bc)
        self.beam_broken_step = field(ti.i32, Bc)
        self.sample_broken = field(ti.i32, S)
        self.sample_bad = field(ti.i32, S)
        #: largest criterion of an intact beam since reset (of those evaluated: exact_criterion)
        self.max_criterion = field(real, ())
        #: (N,) f64 [cm], the path polygon p has travelled since reset, |du_x| + |du_y| +
        #: arm |dphi| summed over the steps of the one-launch kernels, rounded up
        self.polygon_odometer = field(ti.f64, N)
        #: (B,) f64 [cm], a beam surely holds while odometer[i] + odometer[j] + l0 eps stays
        #: at most this (:meth:`judge_beam`; -1e300: judge it at every step)
        self.beam_check_limit = field(ti.f64, Bc)
        #: (N,) vec3, q[0] after the corrector of the last step, kept for the breaking
        #: check that the team kernel runs one pass later (see _advance_team)
        self.q_corrected = field(vec3, N)
        #: team kernel: arrivals at its spin barrier, and a flag set when one timed out
        self.team_arrived = field(ti.i32, ())
        self.team_stuck = field(ti.i32, ())
        #: (2, TEAM_MAX + 1) i32, polygon (row 0) and beam (row 1) ranges of the team threads
        self.team_bounds = field(ti.i32, (2, TEAM_MAX + 1))
        #: (2,) i32, the number of polygons and of beams: the kernels' loop bounds
        self.size = field(ti.i32, 2)
        #: blocks between two steps in flight in the wavefront kernel (see wave_plan)
        self.wave_lag = field(ti.i32, ())
        self._shape = self._shape_of((N, B, V, S))
        # on the CPU a parallel loop costs ~0.1 ms to launch here, and a sleeping thread
        # ~1 ms to wake: the team kernel pays that once per chunk of steps, at every size
        # (L = 20 to 320, benchmarks/bench_table.md)
        from ..runtime import current
        self._runtime = current()    # the fields live as long as this runtime (see fits)
        on_cpu = (current() or {}).get("arch", "cpu") == "cpu"
        self.serial = on_cpu if serial is None else bool(serial)
        self.team = self._team_size(team)     # the team kernel compiles for this many threads
        self.wave_depth = wave_depth(self.team)   # steps the wavefront kernel sweeps together
        #: the wavefront kernel's slots (:meth:`put_slot`): a slot's force lives only from
        #: its beam's pass to its polygon's in one step, and step m of a launch works on
        #: the blocks of its lag, so it keeps slot k in slot_ring[m % wave_depth, k %
        #: ring_width] (:func:`ring_width`), which stays in the caches, instead of in
        #: slot_force, which streams through memory with the layer. Allocated last, for
        #: the wavefront kernel where it runs for ``model`` (else one slot).
        self._plan_bytes = self.field_bytes()
        plan = self._plan(model)
        store, lag, _, _, wave = plan
        self.slot_ring = field(vec3, (self.wave_depth, ring_width(store, lag)) if wave and self.serial
                               else (1, 1))
        self._launched = set()                # the one-launch kernels run (compiled) so far
        self.load(model, plan)

    def field_bytes(self) -> int:
        """Bytes of this engine's fields, the gaps of their layout included."""
        return int(self.layout.offset)

    def alive(self) -> bool:
        """Whether this engine's fields still exist: the Taichi runtime it was built in is
        the current one (a restart, :func:`taichi_shrink.init` with other settings or
        ``force``, drops them)."""
        from ..runtime import current
        return current() is self._runtime

    def fits(self, counts: tuple[int, int, int, int], dt: float, integrator: str = "gear5",
             tension_only: bool = True, contacts: bool = True, serial: bool | None = None,
             team: int | None = None) -> bool:
        """Whether :meth:`load` can take a model of ``counts`` = (polygons, beams, vertices,
        samples) (see :meth:`counts`): the same field shapes (polygons, beam and vertex
        capacities, samples) and the same constants the kernels were compiled with (time
        step, integrator, switches, kernel mode, team threads; the other arguments are the
        constructor's), in the Taichi runtime this engine was built in (a restart drops
        its fields)."""
        from ..runtime import current
        on_cpu = (current() or {}).get("arch", "cpu") == "cpu"
        return (self.alive() and self._shape_of(counts) == self._shape
                and float(dt) == self.dt
                and integrator == self.integrator and bool(tension_only) == self.tension_only
                and bool(contacts) == self.contacts
                and (on_cpu if serial is None else bool(serial)) == self.serial
                and self._team_size(team) == self.team)

    @staticmethod
    def counts(model: Model) -> tuple[int, int, int, int]:
        """(polygons, beams, vertices, samples) of ``model``, for :meth:`fits`."""
        return model.n_polygons, model.n_beams, len(model.polygon_vert_rel), model.n_samples

    @staticmethod
    def counts_of(lattices) -> tuple[int, int, int, int]:
        """:meth:`counts` of the model a batch of ``lattices`` assembles into, without
        assembling it (for :meth:`fits` before a model is built)."""
        return (sum(lat.n_polygons for lat in lattices), sum(lat.n_beams for lat in lattices),
                sum(len(lat.polygon_verts) for lat in lattices), len(lattices))

    @staticmethod
    def _shape_of(counts: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        """The field lengths for ``counts``: polygons, beam and vertex capacities, samples."""
        N, B, V, S = counts
        return N, capacity(B), capacity(V), S

    def load(self, model: Model, plan: tuple | None = None) -> None:
        """Put ``model`` into this engine's fields, at rest with every beam intact: a layer
        of another seed, of the same shapes (:meth:`fits`), runs on the kernels already
        compiled for this engine, which saves building and compiling a new one (what a
        sweep worker does between runs). The result is the same, bit for bit, as on a new
        engine. ``plan``: :meth:`_plan` of ``model``, where it was made already (by the
        constructor, which sizes the slot ring from it)."""
        N, B, V, S = self.counts(model)
        if self._shape_of((N, B, V, S)) != self._shape:
            raise ValueError(f"a model of {N} polygons, {B} beams, {V} vertices and {S} samples does not "
                             f"fit this engine's fields (polygons, beam and vertex capacity, samples: "
                             f"{self._shape})")
        self.model = model
        #: [cm] the length that weighs a polygon's turn in its odometer: the mean rest length
        self.turn_arm = float(np.mean(model.beam_l0)) if B else 1.0
        self.n_beams = B
        self.n_polygons = N
        store, lag, order, beams, wave = plan or self._plan(model)
        if wave and self.serial and not self._ring_holds(store, lag):
            log.debug("the wavefront kernel's slot ring (%s) is too small for this layer: the team "
                      "kernel runs it", self.slot_ring.shape)
            store, lag, order, beams, wave = model, self.wave_plan(model, self.wave_depth, self.team,
                                                                   self._plan_bytes)[0], None, None, False
        # the fields' element k is the model's polygon _order[k], beam _beams[k]
        self._store, self._order, self._beams, self.wave = store, order, beams, wave
        self._ring_fits: dict[int, bool] = {}     # by lag (_check_ring)
        if order is not None:
            self._inv_p, self._inv_b = np.argsort(order), np.argsort(beams)
        # the polygons and the beams in `team` equal shares, one per team thread
        bounds = np.zeros((2, TEAM_MAX + 1), np.int32)
        for row, count in enumerate((N, B)):
            bounds[row, :self.team + 1] = [count * w // self.team for w in range(self.team + 1)]
        self._window = [0.0, 0.0]      # wall and CPU time [s] of the team's launches (_watch_team)
        self._warned = False
        self._upload(self.first_beams(self._store), bounds, lag)
        self.reset()

    def _plan(self, model: Model) -> tuple:
        """How this engine stores and steps ``model``: (the model as stored, the wavefront
        kernel's lag [blocks], the polygon and beam orders or None, whether the wavefront
        kernel runs). The fields store the polygons and beams in the model's order, or,
        where the wavefront kernel runs, by levels (engine/order.py), which shortens its lag.
        The fields' bytes are those without the ring of slots (:func:`ring_width`), which
        is allocated after this plan."""
        nbytes = self._plan_bytes
        lag, wave = self.wave_plan(model, self.wave_depth, self.team, nbytes)
        order = level_order(model) if wave and self.serial and self.storage == "levels" else None
        if order is not None:
            stored, beams = storage_model(model, order)
            lag_s, wave_s = self.wave_plan(stored, self.wave_depth, self.team, nbytes)
            if wave_s and lag_s < lag:
                return stored, lag_s, order, beams, wave_s
        return model, lag, None, None, wave

    @staticmethod
    def first_beams(model: Model) -> np.ndarray:
        """(N + 1,) i32: polygon p's own beams, those whose owner (the end stored first,
        min(i, j)) it is, are first[p] ... first[p + 1] - 1. Raises ValueError unless the
        beams join two polygons and are sorted by their owner (as
        :func:`~taichi_shrink.engine.model.assemble` and
        :func:`~taichi_shrink.engine.order.storage_model` store them)."""
        bi, bj = np.asarray(model.beam_i), np.asarray(model.beam_j)
        owner = np.minimum(bi, bj)
        if np.any(bi == bj) or np.any(np.diff(owner) < 0):
            raise ValueError("the model's beams must join two polygons and be sorted by their first one")
        return np.searchsorted(owner, np.arange(model.n_polygons + 1), side="left").astype(np.int32)

    @staticmethod
    def wave_plan(model: Model, depth: int | None = None, team: int | None = None,
                  field_bytes: int | None = None) -> tuple[int, bool]:
        """The wavefront kernel's lag g [blocks] and whether it runs for this layer with a
        team of ``team`` threads sweeping ``depth`` steps together, its fields taking
        ``field_bytes`` (defaults: the team a default engine has, its :func:`wave_depth`,
        and FIELD_BYTES_PER_POLYGON per polygon).

        Beams reach at most H = max |j - i| polygons ahead of their owner (in the model's
        order up to two rows of the seed grid, as a cell can touch one two rows away; one
        level of :func:`~taichi_shrink.engine.order.level_order` in the order the engine
        stores a layer in for this kernel), so a block of WAVE_BLOCK polygons at step n
        touches the polygons up to H past its end: step n may work on block c once step
        n - 1 is g = 1 + ceil(H / WAVE_BLOCK) blocks ahead, and the two blocks then touch
        disjoint polygons. It runs for layers whose fields take :func:`wave_min_bytes` or
        more and that have at least depth * g blocks (the sweep of the step ``depth``
        later starts behind that of the last step)."""
        if team is None:
            team = Engine._team_size(None)
        if depth is None:
            depth = wave_depth(team)
        if field_bytes is None:
            field_bytes = FIELD_BYTES_PER_POLYGON * model.n_polygons
        H = reach(model.beam_i, model.beam_j)
        lag = 1 + -(-H // WAVE_BLOCK)
        blocks = -(-model.n_polygons // WAVE_BLOCK)
        return lag, blocks >= depth * lag and field_bytes >= wave_min_bytes(team)

    @staticmethod
    def _team_size(team: int | None) -> int:
        """Threads of the team kernel: ``team`` (default: all of the runtime's CPU threads),
        at most the runtime's threads (more would wait forever for each other) and the
        cores this process may run on (they spin while they wait)."""
        from ..runtime import cores, current
        state = current() or {}
        if state.get("arch", "cpu") != "cpu":
            return 1
        threads = int(state.get("threads", 1))
        want = threads if team is None else int(team)
        return max(1, min(want, threads, cores(), TEAM_MAX))

    #: the static layer's arrays, by length: the polygons', the polygons' offsets (one more),
    #: the vertices', the beams'; each of real or of integer numbers, in the model's names
    #: (polygon_first_beam: :meth:`first_beams`; polygon_kick and polygon_drag: from the
    #: masses, moments of inertia, damping rates and the time step)
    UPLOAD = (("polygon", ("polygon_r0", "polygon_kick", "polygon_drag", "polygon_Ds"),
               ("polygon_free", "polygon_sample")),
              ("offset", (), ("polygon_vert_offset", "polygon_beam_offset", "polygon_first_beam")),
              ("vertex", ("polygon_vert_rel",), ()),
              ("beam", ("beam_d0", "beam_l0", "beam_Db", "beam_beta", "beam_d", "beam_inv_eps_th2",
                        "beam_inv_theta_th", "beam_contact_k", "beam_gap_axis", "beam_gap0", "beam_gap_arm",
                        "beam_gap_turn", "beam_gap_margin"),
               ("beam_i", "beam_j", "beam_sample", "beam_slot_i", "beam_slot_j", "beam_edge_i", "beam_edge_j")))

    def _upload(self, first: np.ndarray, bounds: np.ndarray, lag: int) -> None:
        """Put the static layer (:attr:`UPLOAD`; the arrays of polygon_first_beam ``first``,
        team_bounds ``bounds`` and wave_lag ``lag``) into the fields, each padded with zeros
        to its field's length, by one kernel: a kernel per field (``from_numpy``) took
        ~3 s of Taichi compilation for every engine where its kernels were not cached."""
        m = self._store
        free = np.asarray(m.polygon_free) != 0        # the others are never integrated
        kick = np.zeros((m.n_polygons, 2))
        kick[free, 0] = self.half_dt2 / np.asarray(m.polygon_mass)[free]
        kick[free, 1] = self.half_dt2 / np.asarray(m.polygon_inertia)[free]
        gamma = np.asarray(m.polygon_gamma, np.float64)
        drag = np.stack([gamma * np.asarray(m.polygon_mass), gamma * np.asarray(m.polygon_inertia)],
                        axis=1) * self.inv_dt
        derived = {"polygon_first_beam": first, "polygon_kick": kick, "polygon_drag": drag}
        arrays, spec = [], []
        for _, reals, ints in self.UPLOAD:
            for names, dtype in ((reals, np.float64), (ints, np.int32)):
                fields = [getattr(self, name) for name in names]
                length = fields[0].shape[0] if fields else 1
                widths = [f.n if isinstance(f, ti.MatrixField) else 0 for f in fields]   # 0: scalar
                table = np.zeros((length, max(1, sum(max(w, 1) for w in widths))), dtype)
                col, entry = 0, []
                for name, f, w in zip(names, fields, widths):
                    c = np.asarray(derived[name] if name in derived else getattr(m, name), dtype)
                    table[:len(c), col:col + max(w, 1)] = c.reshape(len(c), max(w, 1))
                    entry.append((f, col, w))
                    col += max(w, 1)
                arrays.append(table)
                spec.append(tuple(entry))
        misc = np.concatenate([[self.n_polygons, self.n_beams, lag], bounds.ravel()]).astype(np.int32)
        self._upload_spec = tuple(spec)
        self._upload_kernel(*arrays, misc)

    @ti.kernel
    def _upload_kernel(self, a0: ti.types.ndarray(), a1: ti.types.ndarray(), a2: ti.types.ndarray(),
                       a3: ti.types.ndarray(), a4: ti.types.ndarray(), a5: ti.types.ndarray(),
                       a6: ti.types.ndarray(), a7: ti.types.ndarray(), misc: ti.types.ndarray()):
        """The fields of :attr:`UPLOAD` from its tables a0 ... a7 (real, integer by turns;
        rows: elements, columns: the fields' components side by side, as _upload_spec
        says), size, wave_lag and team_bounds from ``misc``."""
        for a, spec in ti.static(zip((a0, a1, a2, a3, a4, a5, a6, a7), self._upload_spec)):
            self._scatter(a, spec)
        ti.loop_config(serialize=True)
        for _ in range(1):
            self.size[0] = misc[0]
            self.size[1] = misc[1]
            self.wave_lag[None] = misc[2]
            for w in range(TEAM_MAX + 1):
                self.team_bounds[0, w] = misc[3 + w]
                self.team_bounds[1, w] = misc[3 + TEAM_MAX + 1 + w]

    @ti.func
    def _scatter(self, a: ti.template(), spec: ti.template()):
        """Rows of table ``a`` into the fields of ``spec`` ((field, first column, vector
        width or 0 for a scalar field), ...), cast to the fields' type."""
        if ti.static(len(spec) > 0):
            for k in range(a.shape[0]):
                for f, col, width in ti.static(spec):
                    if ti.static(width == 0):
                        f[k] = ti.cast(a[k, col], f.dtype)
                    else:
                        v = f[k]
                        for c in ti.static(range(width)):
                            v[c] = ti.cast(a[k, col + c], f.dtype)
                        f[k] = v

    @staticmethod
    def _np_dtype(field):
        return {ti.f64: np.float64, ti.f32: np.float32, ti.i32: np.int32}[field.dtype]

    def reset(self) -> None:
        """Undeformed, at rest, every beam intact."""
        self._reset_kernel(1 if self.model.n_beams else 0)

    @ti.kernel
    def _reset_kernel(self, intact: ti.i32):
        """Every polygon at rest where it was built, every beam ``intact`` (0 or 1), no
        break, no flag: the state fields of :meth:`reset` in one kernel (a ``fill`` per
        field compiled a kernel for each)."""
        for p in range(self.q_corrected.shape[0]):
            for k in ti.static(range(self.order)):
                self.q[k][p] = ti.Vector([0.0, 0.0, 0.0])
            self.polygon_force[p] = ti.Vector([0.0, 0.0, 0.0])
            self.q_corrected[p] = ti.Vector([0.0, 0.0, 0.0])
            self.polygon_odometer[p] = 0.0
        for k in range(self.slot_force.shape[0]):
            self.slot_force[k] = ti.Vector([0.0, 0.0, 0.0])
        for b in range(self.beam_intact.shape[0]):
            self.beam_intact[b] = intact
            self.beam_broken_at[b] = ti.math.nan
            self.beam_broken_step[b] = -1
            self.beam_check_limit[b] = -1e300
        for k in range(self.sample_broken.shape[0]):
            self.sample_broken[k] = 0
            self.sample_bad[k] = 0
        self.max_criterion[None] = 0

    # ================================================================ the time step
    def step(self, eps: float, n: int) -> None:
        """Advance one time step to imposed strain ``eps`` (step number ``n``)."""
        self.predict()
        self.compute_forces(eps)
        self.integrate()
        self.break_beams(eps, n)

    def compute_forces(self, eps: float) -> None:
        """polygon_force = beams + contacts + substrate + damping, at the current q."""
        self.beam_forces(eps)
        if self.contacts:
            self.contact_forces()
        self.gather_forces()

    def advance(self, n0: int, count: int, eps_per_step: float, eps_base: float = 0.0) -> None:
        """Steps n0+1 ... n0+count at strain eps_n = eps_base + n * eps_per_step.

        In serial mode one launch of the team kernel runs all ``count`` steps (the same
        per-element functions as :meth:`step`, hence the same result bit for bit, on any
        number of team threads); in parallel mode each step launches the kernels of
        :meth:`step`.
        """
        if count <= 0:
            return
        if self.serial:
            if self.wave:
                self._check_ring()
            kernel = self._advance_wave if self.wave else self._advance_team
            wall, cpu = time.perf_counter(), time.process_time()
            self.team_arrived[None] = 0
            kernel(n0, count, eps_per_step, eps_base, int(self.exact_criterion), self.turn_arm,
                   min(float(self.surely_below), 1.0))
            if self.team_stuck[None]:
                self.team_stuck[None] = 0
                raise RuntimeError(
                    f"the team kernel's {self.team} threads did not all start (a barrier timed "
                    f"out): the state is undefined; run with threads = 1")
            if self.wave in self._launched:     # a kernel's first launch compiles it, on one core
                self._watch_team(time.perf_counter() - wall, time.process_time() - cpu)
            self._launched.add(self.wave)
        else:
            for n in range(n0 + 1, n0 + count + 1):
                self.step(eps_base + n * eps_per_step, n)

    def _ring_holds(self, store: Model, lag: int) -> bool:
        """Whether the slot ring holds the live slots of the layer stored as ``store`` at
        a lag of ``lag`` blocks: a row per step swept together, :func:`ring_width` slots
        per row."""
        rows, width = self.slot_ring.shape
        return rows >= self.wave_depth and ring_width(store, lag) <= width

    def _check_ring(self) -> None:
        """Raise unless the wavefront kernel's slot ring holds the live slots of this
        layer at the lag in wave_lag (:func:`ring_width`): an engine planned for the team
        kernel has a ring of one slot, and a wavefront kernel switched on by hand
        (``Engine.wave``, as benchmarks do) or given a longer lag would mix the slots of
        different polygons."""
        lag = int(self.wave_lag[None])
        if lag not in self._ring_fits:
            self._ring_fits[lag] = self._ring_holds(self._store, lag)
        if not self._ring_fits[lag]:
            raise RuntimeError(
                f"the wavefront kernel is switched on for a layer whose slots at a lag of {lag} blocks "
                f"({ring_width(self._store, lag)} per row, {self.wave_depth} rows) do not fit this engine's "
                f"slot ring {tuple(self.slot_ring.shape)}; build the engine where Engine.wave_plan says the "
                f"wavefront kernel runs (it then sizes the ring), or step on the team kernel")

    def _watch_team(self, wall: float, cpu: float) -> None:
        """Add a launch's wall and process CPU time [s] to the current window (launches of
        TEAM_WATCH_LAUNCH s or more: under contention every barrier can cost one of the
        scheduler's time slices, and the launches grow long). At the end of a window of
        TEAM_WATCH s, warn (once per layer loaded) if the team's threads got less than
        TEAM_SHARE of their cores: other processes or threads use them, a descheduled
        team thread holds the others at the barrier, and the run slows down by much more
        than its share of the cores."""
        if self.team < 2 or wall < TEAM_WATCH_LAUNCH:
            return
        self._window[0] += wall
        self._window[1] += cpu
        if self._window[0] < TEAM_WATCH:
            return
        wall, cpu = self._window
        self._window = [0.0, 0.0]
        got = cpu / wall
        if got < TEAM_SHARE * self.team and not self._warned:
            self._warned = True
            log.warning("the team kernel's %d threads got %.2f cores over the last %.1f s of stepping: other "
                        "work shares these cores, and the threads, which spin while they wait for each other, "
                        "lose much more time than that share. Give each run its own cores: run fewer at once, "
                        "or set threads (--threads) to the cores a run can have", self.team, got, wall)

    @ti.kernel
    def _advance_team(self, n0: ti.i32, count: ti.i32, eps_per_step: ti.f64, eps_base: ti.f64, exact: ti.i32,
                      arm: ti.f64, below: ti.f64):
        """``count`` time steps in one launch, by a team of T threads that share every pass
        (T = 1: plainly serial).

        The steps of :meth:`step` in two passes per step instead of four: the breaking
        check of step n-1 runs in the beam pass of step n, just before that beam's force
        (from q_corrected, the corrected positions of step n-1), and the prediction of
        step n+1 right after each polygon's corrector. Every element is computed by the
        same functions, from the same values, as in :meth:`step`; the breaking check
        skips the beams that surely hold (:meth:`beam_step`; all are judged at the first
        check of a launch, and at every check where ``exact``), which breaks the same
        beams. ``arm`` [cm] weighs a turn in the polygons' odometers; a skipped beam's
        criterion surely stays below ``below``.

        Each team thread owns a fixed range of polygons and of beams; a spin barrier
        separates the passes (Taichi's pool wakes a sleeping thread in ~1 ms here, which
        is what a launch per pass would cost). A thread waits at most ~2**31 spins, then
        flags the launch as stuck and stops stepping.
        """
        T = ti.static(self.team)
        for t in range(T * ti.static(TEAM_SPREAD)):
            if t % ti.static(TEAM_SPREAD) == 0:
                w = t // ti.static(TEAM_SPREAD)
                p_lo, p_hi = self.team_range(w, ti.static(0))
                b_lo, b_hi = self.team_range(w, ti.static(1))
                P, Q, buf, lab = self.contact_scratch()
                for p in range(p_lo, p_hi):
                    self.predict_polygon(p)
                ok = self.team_barrier()
                k = 0
                while k < count and ok:
                    n = n0 + 1 + k
                    eps = eps_base + ti.f64(n) * eps_per_step
                    eps_prev = eps_base + ti.f64(n - 1) * eps_per_step
                    crit = ti.cast(0.0, self.max_criterion.dtype)
                    for b in range(b_lo, b_hi):
                        crit = ti.max(crit, self.beam_step(b, k > 0, exact or k == 1, n, eps, eps_prev, arm,
                                                           below, P, Q, buf, lab, 0, False))
                    ti.atomic_max(self.max_criterion[None], crit)
                    ok = self.team_barrier()
                    if ok:
                        for p in range(p_lo, p_hi):
                            self.advance_polygon(p, k + 1 < count, arm, 0, False)
                        ok = self.team_barrier()
                    k += 1
                if ok:                             # breaking check of the last step
                    self.check_last_step(b_lo, b_hi, n0 + count, eps_per_step, eps_base)

    @ti.kernel
    def _advance_wave(self, n0: ti.i32, count: ti.i32, eps_per_step: ti.f64, eps_base: ti.f64, exact: ti.i32,
                      arm: ti.f64, below: ti.f64):
        """``count`` time steps in one launch, swept through the layer as a wavefront of
        D = :attr:`wave_depth` steps: while step n works on block c (of WAVE_BLOCK
        polygons), step n - 1 works on block c + g, step n - 2 on c + 2 g, ... (g:
        :meth:`wave_plan`), and the step D later starts at the bottom of the layer as step
        n leaves its top. Step m of the chunk (m = k D + s) works on block c at
        sweep position c + s g + k B (B blocks; B >= D g). A block is the team kernel's
        pass on it: its own beams (breaking check of the step before, force or contact),
        then its polygons (gather, correct, predict). The blocks of one sweep position
        touch disjoint polygons, each older step's block ahead of the newer ones'; team
        thread w does steps s with s T / D = w, so a block stays in one core's cache
        over D / T steps, and a barrier separates the positions. A layer too large for
        the caches is read from memory about once per D / T steps instead of every
        step. Every element is computed by the same functions, from the same values, as
        in :meth:`step`."""
        T = ti.static(self.team)
        D = ti.static(self.wave_depth)
        for t in range(T * ti.static(TEAM_SPREAD)):
            if t % ti.static(TEAM_SPREAD) == 0:
                w = t // ti.static(TEAM_SPREAD)
                p_lo, p_hi = self.team_range(w, ti.static(0))
                b_lo, b_hi = self.team_range(w, ti.static(1))
                blocks = (self.size[0] + ti.static(WAVE_BLOCK) - 1) // ti.static(WAVE_BLOCK)
                g = self.wave_lag[None]
                P, Q, buf, lab = self.contact_scratch()
                for p in range(p_lo, p_hi):
                    self.predict_polygon(p)
                ok = self.team_barrier()
                crit = ti.cast(0.0, self.max_criterion.dtype)
                last = count - 1                       # the last step: it ends at position end - 1
                end = blocks + (last % D) * g + (last // D) * blocks
                pos = 0
                while pos < end and ok:
                    for s in range(D):
                        if s * T // D == w and pos >= s * g:
                            m = ((pos - s * g) // blocks) * D + s   # step m of the chunk
                            c = (pos - s * g) % blocks               # at block c
                            if m < count:
                                crit = ti.max(crit, self.advance_block(c, m, n0, count, eps_per_step,
                                                                       eps_base, exact, arm, below, P, Q, buf,
                                                                       lab))
                    ok = self.team_barrier()
                    pos += 1
                ti.atomic_max(self.max_criterion[None], crit)
                if ok:                             # breaking check of the last step
                    self.check_last_step(b_lo, b_hi, n0 + count, eps_per_step, eps_base)

    @ti.func
    def advance_block(self, c, m, n0, count, eps_per_step, eps_base, exact, arm, below, P: ti.template(),
                      Q: ti.template(), buf: ti.template(), lab: ti.template()):
        """Step n0 + 1 + m of the wavefront kernel on block c: its own beams, then its
        polygons (P, Q, buf, lab: :meth:`contact_scratch`). Returns the largest breaking
        criterion of the step before."""
        n = n0 + 1 + m
        eps = eps_base + ti.f64(n) * eps_per_step
        eps_prev = eps_base + ti.f64(n - 1) * eps_per_step
        lo = c * ti.static(WAVE_BLOCK)
        hi = ti.min(lo + ti.static(WAVE_BLOCK), self.size[0])
        r = m % ti.static(self.wave_depth)        # the step's row of the slot ring
        crit = ti.cast(0.0, self.max_criterion.dtype)
        for b in range(self.polygon_first_beam[lo], self.polygon_first_beam[hi]):
            crit = ti.max(crit, self.beam_step(b, m > 0, exact or m == 1, n, eps, eps_prev, arm, below,
                                               P, Q, buf, lab, r, True))
        for p in range(lo, hi):
            self.advance_polygon(p, m + 1 < count, arm, r, True)
        return crit

    @ti.func
    def beam_step(self, b, check_prev, judge_all, n, eps, eps_prev, arm, below, P: ti.template(),
                  Q: ti.template(), buf: ti.template(), lab: ti.template(), r, ring: ti.template()):
        """The one-launch kernels' beam work of step n: the breaking check of step n - 1
        (when ``check_prev``; from q_corrected), then the beam's force, or its contact
        once broken (P, Q, buf, lab: :meth:`contact_scratch`). Returns the check's
        criterion (0 without one, or where it was skipped).

        The check judges a beam (:meth:`judge_beam`) where ``judge_all`` (every beam: the
        first check of a launch, or every check with exact_criterion) or where it has
        travelled past its allowance since it was last judged (beam_check_limit); the
        others surely hold, their criteria below ``below``, and are skipped."""
        crit = ti.cast(0.0, self.max_criterion.dtype)
        if check_prev and self.beam_intact[b]:
            travel = (self.polygon_odometer[self.beam_i[b]] + self.polygon_odometer[self.beam_j[b]]
                      + self.beam_l0[b] * eps_prev)
            if judge_all or travel > self.beam_check_limit[b]:
                crit = self.judge_beam(b, eps_prev, n - 1, travel, arm, below)
        self.beam_force(b, eps, r, ring)           # intact beams (broken ones: the contact, or zero)
        if ti.static(self.contacts):
            self.contact_force(b, P, Q, buf, lab, r, ring)   # broken beams
        return crit

    @ti.func
    def check_last_step(self, b_lo, b_hi, n_last, eps_per_step, eps_base):
        """The breaking check of a launch's last step n_last for beams b_lo ... b_hi - 1."""
        eps_last = eps_base + ti.f64(n_last) * eps_per_step
        crit = ti.cast(0.0, self.max_criterion.dtype)
        for b in range(b_lo, b_hi):
            crit = ti.max(crit, self.check_beam(b, eps_last, n_last))
        ti.atomic_max(self.max_criterion[None], crit)

    @ti.func
    def advance_polygon(self, p, predict_next, arm, r, ring: ti.template()):
        """The team kernel's polygon work of a step: gather, correct, keep the corrected
        position for the breaking check and add the step's path to the odometer (``arm``
        [cm] weighs the turn), predict the next step (when there is one)."""
        self.integrate_polygon(p, self.gather_polygon(p, r, ring))
        q = self.q[0][p]
        dq = q - self.q_corrected[p]
        path = ti.cast(ti.abs(dq[0]) + ti.abs(dq[1]) + ti.abs(dq[2]) * arm, ti.f64)
        # rounded up, so that the sums are at least the exact ones
        self.polygon_odometer[p] = (self.polygon_odometer[p] + path * ti.static(1.0 + 8.0 * self.roundoff)) \
            * ti.static(1.0 + 4.0 * 2.0 ** -53)
        self.q_corrected[p] = q
        if predict_next:
            self.predict_polygon(p)

    @ti.func
    def team_range(self, w, what: ti.template()):
        """[lo, hi) of team thread w's polygons (what = 0) or beams (what = 1)."""
        return self.team_bounds[what, w], self.team_bounds[what, w + 1]

    @ti.func
    def team_barrier(self):
        """Wait until every team thread has arrived here (a counter that only grows within
        a launch: the k-th barrier is passed at k * T arrivals). Returns False when it
        timed out or another thread's did (the launch is then abandoned)."""
        ok = True
        if ti.static(self.team > 1):
            T = ti.static(self.team)
            ticket = ti.atomic_add(self.team_arrived[None], 1)
            target = (ticket // T + 1) * T
            spins = 0
            while ti.atomic_add(self.team_arrived[None], 0) < target and spins < ti.static(TEAM_PATIENCE):
                spins += 1
            if spins >= ti.static(TEAM_PATIENCE):
                ti.atomic_or(self.team_stuck[None], 1)
            ok = ti.atomic_or(self.team_stuck[None], 0) == 0
        return ok

    # ---------------------------------------------------------------- kernels
    @ti.kernel
    def predict(self):
        """Gear: Taylor (Pascal-triangle) prediction of the six scaled derivatives;
        Verlet: half kick and drift."""
        ti.loop_config(serialize=self.serial)
        for p in range(self.size[0]):
            self.predict_polygon(p)

    @ti.kernel
    def beam_forces(self, eps: ti.f64):
        """Corotational Timoshenko force and torque of every intact beam (MODEL §2)."""
        ti.loop_config(serialize=self.serial)
        for b in range(self.size[1]):
            self.beam_force(b, eps, 0, False)

    @ti.kernel
    def contact_forces(self):
        """Repulsion between polygons whose beam has broken (MODEL §3)."""
        ti.loop_config(serialize=self.serial)
        for b in range(self.size[1]):
            if not self.beam_intact[b]:            # a work space only for a broken beam's contact
                P, Q, buf, lab = self.contact_scratch()
                self.contact_force(b, P, Q, buf, lab, 0, False)

    @ti.kernel
    def gather_forces(self):
        """Each polygon sums its beams (in beam order), substrate spring and damping."""
        ti.loop_config(serialize=self.serial)
        for p in range(self.size[0]):
            self.polygon_force[p] = self.gather_polygon(p, 0, False)

    @ti.kernel
    def integrate(self):
        """Gear corrector, or the second Verlet half kick; fixed polygons stay put."""
        ti.loop_config(serialize=self.serial)
        for p in range(self.size[0]):
            self.integrate_polygon(p, self.polygon_force[p])
            self.q_corrected[p] = self.q[0][p]

    @ti.kernel
    def break_beams(self, eps: ti.f64, n: ti.i32):
        """Break, irreversibly, every beam whose criterion reaches 1 (MODEL §4)."""
        ti.loop_config(serialize=self.serial)
        for b in range(self.size[1]):
            self.break_beam(b, eps, n)

    # ---------------------------------------------------------------- per element
    @ti.func
    def predict_polygon(self, p):
        """Gear's predictor: the scaled derivatives q_k = dt^k / k! d^k q / dt^k advanced
        by a step, q_k <- sum over m >= k of C(m, k) q_m (Pascal's triangle; the last one
        unchanged), as fifteen sums without products: q_j += q_(j+1) for j = 4 down to
        i, for i = 0 ... 4."""
        if self.polygon_free[p]:
            if ti.static(self.order == 6):
                q = [self.q[0][p], self.q[1][p], self.q[2][p], self.q[3][p], self.q[4][p], self.q[5][p]]
                for i in ti.static(range(5)):
                    for j in ti.static(range(4, i - 1, -1)):
                        q[j] = q[j] + q[j + 1]
                for k in ti.static(range(5)):
                    self.q[k][p] = q[k]
            else:
                self.q[1][p] = self.q[1][p] + self.q[2][p]
                self.q[0][p] = self.q[0][p] + self.q[1][p]

    @ti.func
    def beam_force(self, b, eps, r, ring: ti.template()):
        """Beam b's force and torque on its polygons into their slots (MODEL §2); a broken
        beam's slots get its contact (:meth:`contact_force`), or zero without contacts."""
        if self.beam_intact[b]:
            i, j = self.beam_i[b], self.beam_j[b]
            n, ell, l, th_i, th_j = beam_kinematics(self.beam_d0[b], self.q[0][i], self.q[0][j],
                                                    self.beam_l0[b], eps)
            f_i, f_j = timoshenko_beam(n, ell, l, th_i, th_j, self.beam_Db[b],
                                       self.beam_beta[b], self.beam_d[b])
            self.put_slot(self.beam_slot_i[b], f_i, r, ring)
            self.put_slot(self.beam_slot_j[b], f_j, r, ring)
        elif ti.static(not self.contacts):
            self.put_slot(self.beam_slot_i[b], ti.Vector([0.0, 0.0, 0.0]), r, ring)
            self.put_slot(self.beam_slot_j[b], ti.Vector([0.0, 0.0, 0.0]), r, ring)

    @ti.func
    def put_slot(self, k, f, r, ring: ti.template()):
        """Slot k's force and torque: into slot_force, or where ``ring`` into row r of the
        wavefront kernel's slot_ring."""
        if ti.static(ring):
            self.slot_ring[r, k & ti.static(self.slot_ring.shape[1] - 1)] = f
        else:
            self.slot_force[k] = f

    @ti.func
    def get_slot(self, k, r, ring: ti.template()):
        """Slot k (:meth:`put_slot`)."""
        f = ti.Vector([0.0, 0.0, 0.0])
        if ti.static(ring):
            f = self.slot_ring[r, k & ti.static(self.slot_ring.shape[1] - 1)]
        else:
            f = self.slot_force[k]
        return f

    @ti.func
    def contact_scratch(self):
        """The work space of a contact, made once per thread and passed on by reference
        (template arguments), so that no contact fills its own: P, Q (MAX_VERTS x 2) the
        vertices of the two polygons or pieces, buf (2 MAX_CLIP x 2) and lab (2 MAX_CLIP)
        :func:`clip_overlap`'s."""
        return (ti.Matrix.zero(float, MAX_VERTS, 2), ti.Matrix.zero(float, MAX_VERTS, 2),
                ti.Matrix.zero(float, 2 * MAX_CLIP, 2), ti.Vector([0] * (2 * MAX_CLIP)))

    @ti.func
    def vertex_run(self, p, first, count, V: ti.template(), cos_phi, sin_phi):
        """The current vertices of polygon p from vertex ``first`` on (-1: its last),
        counter-clockwise, at most ``count`` of them, into the rows of V (MAX_VERTS x 2;
        the rows past them are left as they are): how many, p's vertex count and its
        centroid. cos_phi, sin_phi: of p's turn (:func:`~.physics.turn_cos_sin`)."""
        start = self.polygon_vert_offset[p]
        nv = self.polygon_vert_offset[p + 1] - start
        qp = self.q[0][p]
        c = self.polygon_r0[p] + ti.Vector([qp[0], qp[1]])
        w = ti.min(nv, count, MAX_VERTS)
        k = first
        if k < 0:
            k += nv
        for t in range(w):
            v = c + rotate(self.polygon_vert_rel[start + k], cos_phi, sin_phi)
            V[t, 0] = v[0]
            V[t, 1] = v[1]
            k += 1
            if k == nv:
                k = 0
        return w, nv, c

    @ti.func
    def may_touch(self, b):
        """False when polygons i and j are surely apart (see :meth:`gap_reach`): skips the
        exact overlap for open cracks."""
        return self.gap_reach(b) >= 0.0

    @ti.func
    def gap_reach(self, b):
        """An upper bound of how far polygon i reaches past polygon j along n, the rest
        normal of their shared edge (from i to j) [cm]; negative: surely apart.

        At rest i reaches gap0 beyond j's nearest vertex along n. A rotation by phi moves
        a vertex v about the centroid to v + phi (z x v) + w with |w| <= |v| phi^2 (1/2 +
        |phi|/6), and any vertex by at most |phi| |v|. The edge's two ends lead i's reach
        (j's from the other side); every other vertex of i stays ``margin`` behind them
        at rest. So i reaches at most u_i . n + max(phi_i t_1, phi_i t_2) + arm_i phi_i^2
        (1/2 + |phi_i|/6), or |phi_i| arm_i - margin_i if an other vertex leads, with t the
        ends' (z x v) . n; the same bound from below for j."""
        i, j = self.beam_i[b], self.beam_j[b]
        n = self.beam_gap_axis[b]
        qi, qj = self.q[0][i], self.q[0][j]
        arm = self.beam_gap_arm[b]
        turn = self.beam_gap_turn[b]
        margin = self.beam_gap_margin[b]
        pi, pj = qi[2], qj[2]
        ahead_i = ti.max(ti.max(pi * turn[0], pi * turn[1]) + arm[0] * pi * pi * (0.5 + ti.abs(pi) / 6.0),
                         ti.abs(pi) * arm[0] - margin[0])
        behind_j = ti.min(ti.min(pj * turn[2], pj * turn[3]) - arm[1] * pj * pj * (0.5 + ti.abs(pj) / 6.0),
                          margin[1] - ti.abs(pj) * arm[1])
        return (self.beam_gap0[b] + qi[0] * n[0] + qi[1] * n[1] + ahead_i
                - (qj[0] * n[0] + qj[1] * n[1]) - behind_j)

    @ti.func
    def contact_force(self, b, P: ti.template(), Q: ti.template(), buf: ti.template(), lab: ti.template(), r,
                      ring: ti.template()):
        """Contact of the two polygons of a broken beam (MODEL §3), zero when apart (P, Q,
        buf, lab: :meth:`contact_scratch`)."""
        if not self.beam_intact[b]:
            f_i = ti.Vector([0.0, 0.0, 0.0])
            f_j = ti.Vector([0.0, 0.0, 0.0])
            if self.may_touch(b):
                f_i, f_j = self.overlap_force(b, P, Q, buf, lab)
            self.put_slot(self.beam_slot_i[b], f_i, r, ring)
            self.put_slot(self.beam_slot_j[b], f_j, r, ring)

    @ti.func
    def pair_turns(self, b):
        """(cos phi_i, sin phi_i, cos phi_j, sin phi_j) of the turns of beam b's polygons
        (:func:`~.physics.turn_cos_sin`)."""
        ci, si = turn_cos_sin(self.q[0][self.beam_i[b]][2])
        cj, sj = turn_cos_sin(self.q[0][self.beam_j[b]][2])
        return ti.Vector([ci, si, cj, sj])

    @ti.func
    def clip_pair(self, b, whole, turns, P: ti.template(), Q: ti.template(), buf: ti.template(),
                  lab: ti.template()):
        """The overlap of polygons i and j of beam b: of their pieces around the shared edge
        (``whole`` 0: four vertices each, from the vertex before the edge on; P's clipped
        by Q's edges from the shared edge on, so that for an open crack the first clip
        empties it), or of the whole polygons (``whole`` 1), which are apart, without a
        clip, where every vertex of i lies outside j's shared edge (what the whole clip's
        first edge would find). Returns :func:`clip_overlap`'s (area, centroid, count, p1,
        p2, cut) and the centroids of i and j. turns: :meth:`pair_turns`; P, Q, buf, lab:
        :meth:`contact_scratch`."""
        i, j = self.beam_i[b], self.beam_j[b]
        e_i, e_j = self.beam_edge_i[b], self.beam_edge_j[b]
        first_i, first_j, count, e0 = e_i - 1, e_j - 1, WINDOW, 1
        if whole:
            first_i, first_j, count, e0 = 0, 0, MAX_VERTS, e_j
        n_p, nv_p, c_i = self.vertex_run(i, first_i, count, P, turns[0], turns[1])
        n_q, nv_q, c_j = self.vertex_run(j, first_j, count, Q, turns[2], turns[3])
        p_cut = 0                                        # P's piece's edge back to its first vertex
        q_cut = -1                                       # Q's piece's edge through Q
        if not whole:
            p_cut = ti.cast(nv_p > WINDOW, ti.i32)
            if nv_q > WINDOW:
                q_cut = WINDOW - 1
        touch = True
        if whole:                                        # apart if all of i lies outside j's shared edge
            e1 = e_j + 1
            if e1 == n_q:
                e1 = 0
            a = ti.Vector([Q[e_j, 0], Q[e_j, 1]])
            ab = ti.Vector([Q[e1, 0], Q[e1, 1]]) - a
            touch = False
            for k in range(n_p):
                if cross2(ab, ti.Vector([P[k, 0], P[k, 1]]) - a) >= 0.0:
                    touch = True
                    break
        area = 0.0
        centroid = ti.Vector([0.0, 0.0])
        count_x = 0
        p1 = ti.Vector([0.0, 0.0])
        p2 = ti.Vector([0.0, 0.0])
        cut = 1
        if touch:
            area, centroid, count_x, p1, p2, cut = clip_overlap(P, n_p, Q, n_q, e0, p_cut, q_cut, buf, lab, MAX_CLIP)
        return area, centroid, count_x, p1, p2, cut, c_i, c_j

    @ti.func
    def overlap_force(self, b, P: ti.template(), Q: ti.template(), buf: ti.template(), lab: ti.template()):
        """F = Y A_ov / L_ij, normal to the contact line, applied at its middle.

        Displacements are small beside a polygon, so two neighbours overlap in a thin
        sliver along their shared edge: the overlap of the polygons' pieces around that
        edge is theirs unless it reaches a piece's cut or is empty (:meth:`clip_pair`).
        Then the polygons are apart if all of i lies outside j's shared edge (an open
        crack: the whole clip's first edge would empty i), and else clipped whole. The
        two clips are one loop over ``whole``, so that Taichi compiles the clip once per
        kernel: two inlined clips made it compile several times slower."""
        f_i = ti.Vector([0.0, 0.0, 0.0])
        f_j = ti.Vector([0.0, 0.0, 0.0])
        area = 0.0
        centroid = ti.Vector([0.0, 0.0])
        count = 0
        p1 = ti.Vector([0.0, 0.0])
        p2 = ti.Vector([0.0, 0.0])
        c_i = ti.Vector([0.0, 0.0])
        c_j = ti.Vector([0.0, 0.0])
        turns = self.pair_turns(b)                       # once for both clips
        for whole in range(2):
            area, centroid, count, p1, p2, cut, c_i, c_j = self.clip_pair(b, whole, turns, P, Q, buf, lab)
            if not (cut or area == 0.0):
                break
        if area > 0.0:
            normal = ti.Vector([0.0, 0.0])
            point = centroid
            if count >= 2 and (p2 - p1).norm() > 0.0:
                line = (p2 - p1).normalized()
                normal = ti.Vector([-line[1], line[0]])
                if normal.dot(c_j - c_i) < 0.0:
                    normal = -normal
                point = 0.5 * (p1 + p2)
            else:                                        # one inside the other: along the chord
                normal = (c_j - c_i).normalized()
            F = self.beam_contact_k[b] * area * normal   # force on j
            f_j = ti.Vector([F[0], F[1], cross2(point - c_j, F)])
            f_i = ti.Vector([-F[0], -F[1], cross2(point - c_i, -F)])
        return f_i, f_j

    @ti.func
    def substrate_force(self, p, u):
        """F^s = -D_s (r - r^0) (MODEL §3)."""
        return -self.polygon_Ds[p] * ti.Vector([u[0], u[1], 0.0])

    @ti.func
    def damping_force(self, p, q1):
        """F^d = -gamma m v, M^d = -gamma J omega (MODEL §3), from the scaled first
        derivative q1 = (v, omega) dt: -(gamma m / dt) q1 (polygon_drag)."""
        c = self.polygon_drag[p]
        return -ti.Vector([c[0] * q1[0], c[0] * q1[1], c[1] * q1[2]])

    @ti.func
    def gather_polygon(self, p, r, ring: ti.template()):
        """The total force and torque on polygon p: its beams' slots in order, substrate,
        damping."""
        f = ti.Vector([0.0, 0.0, 0.0])
        for k in range(self.polygon_beam_offset[p], self.polygon_beam_offset[p + 1]):
            f += self.get_slot(k, r, ring)
        f += self.substrate_force(p, self.q[0][p])
        f += self.damping_force(p, self.q[1][p])
        return f

    @ti.func
    def integrate_polygon(self, p, f):
        if self.polygon_free[p]:
            kick = self.polygon_kick[p]                # dt^2 / 2m, dt^2 / 2J: a dt^2 / 2
            q2_new = ti.Vector([f[0] * kick[0], f[1] * kick[0], f[2] * kick[1]])
            if ti.static(self.order == 6):
                corr = q2_new - self.q[2][p]
                for k in ti.static(range(6)):
                    self.q[k][p] = self.q[k][p] + GEAR_CORRECTOR[k] * corr
            else:
                self.q[2][p] = q2_new
                self.q[1][p] = self.q[1][p] + q2_new

    @ti.func
    def break_beam(self, b, eps, n):
        ti.atomic_max(self.max_criterion[None], self.check_beam(b, eps, n))   # max: order-free

    @ti.func
    def check_beam(self, b, eps, n):
        """Breaking check of beam b at step n, strain eps, from q_corrected (= q[0] here
        after the corrector); breaks it when its criterion reaches 1 (MODEL §4). Returns
        the criterion (0 for a broken beam)."""
        crit = ti.cast(0.0, self.max_criterion.dtype)
        if self.beam_intact[b]:
            crit, _, _, _, _ = self.judge(b, eps, n)
        return crit

    @ti.func
    def judge(self, b, eps, n):
        """The breaking check of intact beam b (:meth:`check_beam`); returns its criterion and
        kinematics (ell, l, Theta^i, Theta^j)."""
        i, j = self.beam_i[b], self.beam_j[b]
        _, ell, l, th_i, th_j = beam_kinematics(self.beam_d0[b], self.q_corrected[i], self.q_corrected[j],
                                                self.beam_l0[b], eps)
        crit = breaking_criterion(ell, l, th_i, th_j, self.beam_inv_eps_th2[b],
                                  self.beam_inv_theta_th[b], self.tension_only)
        if crit >= 1.0:
            self.beam_intact[b] = 0
            self.beam_broken_at[b] = eps
            self.beam_broken_step[b] = n
            ti.atomic_add(self.sample_broken[self.beam_sample[b]], 1)
        return crit, ell, l, th_i, th_j

    @ti.func
    def judge_beam(self, b, eps, n, travel, arm, below):
        """:meth:`check_beam` of intact beam b, which then, if it holds, may travel another
        :func:`~.physics.check_allowance` (to ``below``) before it must be judged again: its
        limit is ``travel`` (odometer[i] + odometer[j] + l0 eps [cm]) plus that allowance,
        or -1e300 where the allowance is within the rounding of the sums. Returns the
        criterion."""
        crit, ell, l, th_i, th_j = self.judge(b, eps, n)
        limit = -1e300
        if crit < below:
            w = ti.cast(check_allowance(ell, l, th_i, th_j, self.beam_inv_eps_th2[b], self.beam_inv_theta_th[b],
                                        arm, below, self.tension_only, ti.static(self.roundoff)), ti.f64)
            if w > 64.0 * 2.0 ** -53 * travel:
                limit = travel + w
        self.beam_check_limit[b] = limit
        return crit

    @ti.kernel
    def check_state(self, max_disp: float) -> ti.i32:
        """Flag samples with non-finite or runaway displacements/rotations; returns how many
        samples are flagged (now or before). Serial loops: they run between chunks of
        steps, when the team threads are asleep and waking them costs more than the loops."""
        ti.loop_config(serialize=True)
        for p in range(self.size[0]):
            if self.polygon_free[p]:
                u = self.q[0][p]
                d = ti.sqrt(u[0] * u[0] + u[1] * u[1])
                if not (d <= max_disp) or not (ti.abs(u[2]) <= 1.0):
                    self.sample_bad[self.polygon_sample[p]] = 1
        flagged = 0
        ti.loop_config(serialize=True)
        for s in range(self.sample_bad.shape[0]):
            flagged += self.sample_bad[s]
        return flagged

    @ti.kernel
    def total_broken(self) -> ti.i32:
        """Broken beams of all samples together."""
        n = 0
        ti.loop_config(serialize=True)
        for s in range(self.sample_broken.shape[0]):
            n += self.sample_broken[s]
        return n

    @ti.kernel
    def _sample(self, eps: ti.f64, q: ti.types.ndarray(dtype=ti.f64, ndim=2),
                eps_b: ti.types.ndarray(dtype=ti.f64, ndim=1), theta: ti.types.ndarray(dtype=ti.f64, ndim=1),
                broken_at: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        # serial loops: the team threads are asleep between launches, and waking them
        # costs more than these ~0.5 ms of work
        ti.loop_config(serialize=True)
        for p in range(self.size[0]):
            for c in ti.static(range(3)):
                q[p, c] = ti.cast(self.q[0][p][c], ti.f64)
        ti.loop_config(serialize=True)
        for b in range(self.size[1]):
            i, j = self.beam_i[b], self.beam_j[b]
            _, ell, l, th_i, th_j = beam_kinematics(self.beam_d0[b], self.q[0][i], self.q[0][j],
                                                    self.beam_l0[b], eps)
            eps_b[b] = ti.cast((ell - l) / l, ti.f64)
            theta[b] = ti.cast(ti.max(ti.abs(th_i), ti.abs(th_j)), ti.f64)
            broken_at[b] = self.beam_broken_at[b]

    # ================================================================ host side
    def sample(self, eps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The state at imposed strain ``eps``, in one launch: q[0] (N, 3) = (u_x, u_y [cm],
        phi [rad]), and per beam eps_b, max(|Theta^i|, |Theta^j|) [rad] at the current
        positions and broken_at (NaN while intact), all f64."""
        N, B = self.n_polygons, self.n_beams
        q = np.empty((N, 3))
        beams = np.empty((3, max(B, 1)))
        self._sample(eps, q, beams[0], beams[1], beams[2])
        q, beams = self.polygons_in_model_order(q), self.beams_in_model_order(beams[:, :B].T).T
        return q, beams[0], beams[1], beams[2]

    def polygons_in_model_order(self, a: np.ndarray) -> np.ndarray:
        """A per-polygon array of the fields (their order, N or more rows) in the model's
        order (N rows)."""
        a = a[:self.n_polygons]
        return a if self._order is None else a[self._inv_p]

    def beams_in_model_order(self, a: np.ndarray) -> np.ndarray:
        """A per-beam array of the fields (their order, B or more rows) in the model's
        order (B rows)."""
        a = a[:self.n_beams]
        return a if self._beams is None else a[self._inv_b]

    #: the evolving state besides q: per beam, and per sample
    BEAM_STATE = ("beam_intact", "beam_broken_at", "beam_broken_step")
    SAMPLE_STATE = ("sample_broken",)

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The whole evolving state, in the model's order (for a checkpoint): q0 ... q{K-1}
        (N, 3), each of BEAM_STATE (B,), each of SAMPLE_STATE (S,)."""
        out = {f"q{k}": self.polygons_in_model_order(f.to_numpy()) for k, f in enumerate(self.q)}
        out.update({name: self.beams_in_model_order(getattr(self, name).to_numpy()) for name in self.BEAM_STATE})
        out.update({name: getattr(self, name).to_numpy() for name in self.SAMPLE_STATE})
        return out

    def set_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Put a state of :meth:`state_arrays` back (beam arrays may carry padding rows past
        B, as checkpoints of earlier versions stored them); q_corrected = q0, as between
        steps."""
        N, B = self.n_polygons, self.n_beams
        for k, f in enumerate(self.q):
            a = np.asarray(arrays[f"q{k}"])[:N]
            f.from_numpy((a if self._order is None else a[self._order]).astype(self._np_dtype(f)))
        for name in self.BEAM_STATE:
            f = getattr(self, name)
            full = f.to_numpy()
            a = np.asarray(arrays[name])[:B]
            full[:B] = a if self._beams is None else a[self._beams]
            f.from_numpy(full)
        for name in self.SAMPLE_STATE:
            getattr(self, name).from_numpy(np.asarray(arrays[name]))
        self.q_corrected.copy_from(self.q[0])

    def get_q(self, k: int = 0) -> np.ndarray:
        """(N, 3) array of the k-th scaled derivative (k = 0: u_x, u_y, phi)."""
        return self.polygons_in_model_order(self.q[k].to_numpy().astype(np.float64))

    def set_q(self, q0: np.ndarray, q1: np.ndarray | None = None) -> None:
        """Set displacements/rotations (and optionally q1 = velocity * dt); other orders zero."""
        dtype = self._np_dtype(self.q[0])
        for k, f in enumerate(self.q):
            arr = np.zeros((self.n_polygons, 3))
            if k == 0:
                arr[:] = q0
            elif k == 1 and q1 is not None:
                arr[:] = q1
            if self._order is not None:
                arr = arr[self._order]
            f.from_numpy(arr.astype(dtype))
        self.q_corrected.copy_from(self.q[0])

    def forces(self) -> np.ndarray:
        """(N, 3) polygon forces and torques of the last :meth:`compute_forces`."""
        return self.polygons_in_model_order(self.polygon_force.to_numpy().astype(np.float64))

    def _per_beam(self, kernel, dtype) -> np.ndarray:
        """(B,) values that ``kernel`` writes for every stored beam, in the model's order."""
        out = np.zeros(self.model.n_beams, dtype)
        if self.model.n_beams:
            kernel(out)
        return self.beams_in_model_order(out)

    def contact_reach(self) -> np.ndarray:
        """(B,) :meth:`gap_reach` of every beam at the current positions [cm]."""
        return self._per_beam(self._contact_reach, np.float64)

    @ti.kernel
    def _contact_reach(self, out: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        ti.loop_config(serialize=self.serial)
        for b in range(self.size[1]):
            out[b] = ti.cast(self.gap_reach(b), ti.f64)

    def check_allowances(self, eps: float, arm: float | None = None, below: float = 1.0) -> np.ndarray:
        """(B,) :func:`~.physics.check_allowance` of every beam at the current positions
        (q[0]) and strain ``eps``, to criterion ``below`` [cm]; 0 for a broken beam.
        ``arm`` [cm]: what weighs a turn (default: the one-launch kernels' :attr:`turn_arm`)."""
        arm = self.turn_arm if arm is None else float(arm)
        return self._per_beam(lambda out: self._check_allowances(out, float(eps), arm, float(below)), np.float64)

    @ti.kernel
    def _check_allowances(self, out: ti.types.ndarray(dtype=ti.f64, ndim=1), eps: ti.f64, arm: ti.f64,
                          below: ti.f64):
        ti.loop_config(serialize=self.serial)
        for b in range(self.size[1]):
            w = 0.0
            if self.beam_intact[b]:
                _, ell, l, th_i, th_j = beam_kinematics(self.beam_d0[b], self.q[0][self.beam_i[b]],
                                                        self.q[0][self.beam_j[b]], self.beam_l0[b], eps)
                w = check_allowance(ell, l, th_i, th_j, self.beam_inv_eps_th2[b], self.beam_inv_theta_th[b], arm,
                                    below, self.tension_only, ti.static(self.roundoff))
            out[b] = ti.cast(w, ti.f64)

    def contact_pieces(self) -> np.ndarray:
        """(B,) i32: what the pieces of each beam's two polygons around their shared edge
        (:meth:`clip_pair`) give at the current positions, whatever the beam's state:
        0 no overlap, 1 an overlap that is the polygons' (the contact needs no more), 2
        an overlap that reaches a piece's cut (the contact clips the whole polygons)."""
        return self._per_beam(self._contact_pieces, np.int32)

    @ti.kernel
    def _contact_pieces(self, out: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        ti.loop_config(serialize=self.serial)
        for b in range(self.size[1]):
            P, Q, buf, lab = self.contact_scratch()
            area, centroid, count, p1, p2, cut, c_i, c_j = self.clip_pair(b, 0, self.pair_turns(b), P, Q, buf,
                                                                          lab)
            code = 0
            if area > 0.0:
                code = 1 + cut
            out[b] = code

    def beam_end_forces(self) -> np.ndarray:
        """(B, 2, 3) force/torque of each beam (or contact) on its ends i and j, as the
        last :meth:`compute_forces`, :meth:`step` or team-kernel launch left them in
        slot_force (the wavefront kernel keeps its slots in slot_ring)."""
        m = self._store
        sf = self.slot_force.to_numpy().astype(np.float64)
        return self.beams_in_model_order(np.stack([sf[m.beam_slot_i], sf[m.beam_slot_j]], axis=1))

    def broken(self) -> tuple[np.ndarray, np.ndarray]:
        """(broken_at, broken_step) of every beam."""
        return (self.beams_in_model_order(self.beam_broken_at.to_numpy()),
                self.beams_in_model_order(self.beam_broken_step.to_numpy()).astype(np.int64))

    def set_intact(self, intact: np.ndarray) -> None:
        arr = np.zeros(self.beam_intact.shape[0], np.int32)
        intact = np.asarray(intact)
        arr[: len(intact)] = intact if self._beams is None else intact[self._beams]
        self.beam_intact.from_numpy(arr)

    def kinetic_energy(self) -> np.ndarray:
        """(S,) kinetic energy of each sample [erg] (summed in numpy: deterministic)."""
        v = self.get_q(1) / self.dt
        m = self.model
        ke = 0.5 * (m.polygon_mass * (v[:, 0] ** 2 + v[:, 1] ** 2) + m.polygon_inertia * v[:, 2] ** 2)
        return np.array([ke[m.polygon_offset[s]:m.polygon_offset[s + 1]].sum() for s in range(m.n_samples)])

    def take_max_criterion(self) -> float:
        """Largest breaking criterion of an intact beam since the last call."""
        v = float(self.max_criterion[None])
        self.max_criterion[None] = 0
        return v

    def broken_counts(self) -> np.ndarray:
        return self.sample_broken.to_numpy().astype(np.int64)

    def bad_samples(self, max_disp: float) -> np.ndarray:
        """Samples flagged by :meth:`check_state` (ever, in this run)."""
        if self.check_state(max_disp) == 0:
            return np.zeros(0, np.int64)
        return np.nonzero(self.sample_bad.to_numpy())[0]
