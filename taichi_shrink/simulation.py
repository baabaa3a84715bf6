"""Runs: load the layer, drive the strain, record the history, write run files.

Two loading protocols (MODEL §5):

``rate``
    the imposed strain rises linearly, eps_n = n * strain_rate * dt at step n;
``relax``
    the strain is raised in steps of ``relax_step``; after each, the layer relaxes at
    fixed strain until its kinetic energy falls below the tolerance. This is the
    rate-independent reference of the quasi-static study.

:func:`simulate` runs one sample; :func:`simulate_batch` runs several samples (other
seeds, other delta) as one system, which gives each sample the same result as running
it alone.
"""

from __future__ import annotations

import json
import logging
import math
import numbers
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterable, Protocol, Sequence

import numpy as np

from .atomic import atomic_write
from .engine import Engine, SampleSpec, assemble
from .errors import NumericalInstabilityError, ParameterError
from .lattice import Lattice, build_lattice, check_memory, draw_thresholds
from .params import Params
from .runfile import RunData, check_run_path, versions, write_run
from .runtime import current, init

__all__ = ["Simulation", "RunResult", "simulate", "simulate_batch", "Observer", "read_checkpoint",
           "CHECKPOINT_FORMAT", "stable_omega_dt"]

log = logging.getLogger(__name__)


class Observer(Protocol):
    """Something that wants the state at chosen strains (a movie, PNG stills).

    An observer of a run that resumes from a checkpoint may also have a method
    ``resume(strain, states)``: the run goes on from ``strain``, and ``states`` maps each
    snapshot strain the run has passed to the state stored there (what the uninterrupted
    run gave at that strain). Without it, an observer that asks for a strain the run has
    passed stops the resumed run with a ParameterError.
    """

    def next_strain(self) -> float: ...
    def update(self, state: Any) -> None: ...
    def close(self) -> None: ...


@dataclass
class RunResult:
    """The outcome of one sample: its run data and timing (not written to the file)."""

    data: RunData
    steps: int            #: time steps of the whole run
    wall_time: float      #: [s] of this call's stepping
    path: Path | None = None
    #: the step this call began at: 0, or the checkpoint's step where the run resumed
    first_step: int = 0

    @property
    def broken_at(self) -> np.ndarray:
        return self.data.beams["broken_at"]

    @property
    def onset_strain(self) -> float:
        """Strain of the first beam break (NaN if none broke)."""
        b = self.broken_at
        return float(np.nanmin(b)) if np.isfinite(b).any() else math.nan

    @property
    def broken_fraction(self) -> float:
        return float(np.isfinite(self.broken_at).mean()) if self.broken_at.size else 0.0


#: what a checkpoint file says it is (its metadata's ``format``): an npz archive of the
#: engine's state arrays (:meth:`Engine.state_arrays`), the history (``hist_*``) and the
#: stored snapshots' arrays (``snap{k}_{sample}_{name}``), and ``meta_json``, the UTF-8
#: JSON of everything else: no pickles, so reading one runs no code of the file's
CHECKPOINT_FORMAT = "taichi-shrink checkpoint 2"
#: the columns of a history row, as a checkpoint stores them
_HIST_COLUMNS = ("step", "time", "strain", "broken", "kinetic_energy")


def _plain(x):
    """numpy scalars as the Python numbers JSON takes (the same values)."""
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"a {type(x).__name__} is not written to a checkpoint")


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The metadata and the arrays of a checkpoint file (:data:`CHECKPOINT_FORMAT`);
    InputFileError naming the file where it cannot be read or is no checkpoint of this
    version."""
    from .errors import InputFileError
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if "meta_json" not in arrays:
            raise ValueError("no checkpoint metadata: an earlier version's checkpoint, or no checkpoint")
        meta = json.loads(arrays.pop("meta_json").tobytes().decode())
        if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"not a {CHECKPOINT_FORMAT!r} file")
    except Exception as exc:
        raise InputFileError(f"checkpoint {str(path)!r} cannot be read ({exc}); remove it to start the "
                             f"run afresh") from None
    return meta, arrays


def _first_step_at(target: float, per_step: float) -> int:
    """Smallest n with n * per_step >= target."""
    n = max(int(math.ceil(target / per_step)), 0)
    while n > 0 and (n - 1) * per_step >= target:
        n -= 1
    while n * per_step < target:
        n += 1
    return n


def _next_record(strain: float, every: float, done: int) -> tuple[int, float]:
    """The history row after row ``done``: the smallest k > done with k * every > strain,
    and that strain k * every, computed directly (the same k as counting up one row at a
    time, which took ~1e294 rounds for every = 1e-300). Where the rows are closer than
    the strain's float resolution (strain / every >= 2^52), the next row is simply the
    next strain above ``strain`` (k stays ``done``): a record_every below the strain of one
    step records every step."""
    q = strain / every
    if not q < 2.0**52:
        return done, math.nextafter(strain, math.inf)
    k = max(done + 1, math.floor(q) + 1)       # the rounded quotient may be one off
    while k > done + 1 and (k - 1) * every > strain:
        k -= 1
    while k * every <= strain:
        k += 1
    return k, k * every


def stable_omega_dt(integrator: str, gamma_dt: float) -> tuple[float, str]:
    """The largest omega_max * dt at which ``integrator`` is taken to be stable, and a
    sentence saying why (for the time-step warning and the instability error).

    omega_max is an upper bound of the highest angular frequency omega, 1.6-1.8 times it
    on random lattices (:meth:`~taichi_shrink.engine.model.Model.omega_max`); ``gamma_dt``
    is the substrate damping rate gamma [1/s] times dt. The Gear step (undamped) is
    unstable above omega dt ~ 0.31, so omega_max dt <~ 0.5. The velocity Verlet step, whose
    drag -gamma m v takes the half-step velocity, is stable for omega dt < sqrt(4 - 2
    gamma dt) (its amplification matrix: 2 undamped, 1.98 at the default gamma dt = 0.04),
    which omega_max dt below that guarantees."""
    if integrator == "verlet":
        bound = math.sqrt(max(4.0 - 2.0 * gamma_dt, 0.0))
        return bound, (f"velocity Verlet needs omega*dt < sqrt(4 - 2 gamma*dt) = {bound:.2f} of the highest "
                       f"frequency (2 undamped), which omega_max*dt < {bound:.2f} guarantees")
    return 0.5, "the Gear integrator needs <~ 0.3 of the highest frequency, i.e. omega_max*dt <~ 0.5"


def _param_list(params: Any) -> list[Params]:
    """The samples of a batch: one Params, or a sequence of them; a ParameterError for
    anything else (a dict, None, a number), naming it."""
    if isinstance(params, Params):
        return [params]
    if isinstance(params, (str, bytes, Mapping)) or not isinstance(params, Iterable):
        raise ParameterError(f"parameter 'params' = {params!r:.200} must be a taichi_shrink.Params or a list of "
                             f"them (from a dict of values: Params(**values))")
    plist = list(params)
    for k, p in enumerate(plist):
        if not isinstance(p, Params):
            raise ParameterError(f"parameter 'params' holds {p!r:.200} at position {k}; each sample must be a "
                                 f"taichi_shrink.Params (from a dict of values: Params(**values))")
    return plist


def _strain_list(values: Any, name: str) -> list[float]:
    """``values`` (a sequence of strains) as floats; a ParameterError naming ``name`` for a
    single number, a string or anything not a list of numbers."""
    if isinstance(values, (str, bytes, numbers.Number)) or not isinstance(values, Iterable):
        raise ParameterError(f"parameter {name!r} = {values!r:.200} must be a list of strains, e.g. [0.01, 0.02]")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ParameterError(f"parameter {name!r} holds {v!r:.100}; each strain must be a number")
        out.append(float(v))
    return out


def _check_run_options(until: float, snapshot_at: Any, observers: Any, checkpoint: Any,
                       checkpoint_every: Any) -> list[float]:
    """The options of :meth:`Simulation.run`, checked (a ParameterError naming the first
    bad one); returns the snapshot strains, sorted."""
    if not (0 < until <= 0.5):
        raise ParameterError(f"parameter 'until' = {until!r} is out of range; allowed: 0 < until <= 0.5")
    snaps = sorted(_strain_list(snapshot_at, "snapshot_at"))
    for x in snaps:
        if not (0 <= x <= until):
            raise ParameterError(f"snapshot strain {x:g} is outside the run; allowed: 0 <= strain <= until = {until:g}")
    if isinstance(observers, (str, bytes)) or not isinstance(observers, Iterable):
        raise ParameterError(f"parameter 'observers' = {observers!r:.200} must be a list of observers "
                             f"(objects with next_strain, update and close: simulation.Observer)")
    if checkpoint_every is not None and checkpoint is None:
        raise ParameterError(f"parameter 'checkpoint_every' = {checkpoint_every!r} needs a checkpoint file: "
                             f"give checkpoint=PATH too")
    if checkpoint_every is not None and (isinstance(checkpoint_every, bool)
                                         or not isinstance(checkpoint_every, numbers.Real)
                                         or not 0 < checkpoint_every < until):
        raise ParameterError(f"parameter 'checkpoint_every' = {checkpoint_every!r} is out of range; allowed: a "
                             f"strain interval, 0 < checkpoint_every < until = {until:g}")
    return snaps


class Simulation:
    """A batch of samples ready to run.

    Parameters
    ----------
    params : one :class:`Params` or a list (one per sample; they must share the loading
        and numerics parameters, see :data:`taichi_shrink.engine.BATCH_SHARED`).
    lattices : optional prebuilt lattices (default: built from each sample's parameters).
    serial : force the team kernel (True) or the per-step kernels (False); default by size.
    team : threads of the team kernel (default: the runtime's threads, at most the cores).
    engine : the engine of an earlier Simulation to run this batch on, in the same Taichi
        runtime (:meth:`Engine.load`: its compiled kernels are kept, the layer and state
        replaced; same result as a new engine). It must fit (:meth:`Engine.fits`), else
        ParameterError. Default: a new engine.
    """

    def __init__(self, params: Params | Sequence[Params], lattices: Sequence[Lattice] | None = None,
                 *, serial: bool | None = None, team: int | None = None,
                 engine: Engine | None = None) -> None:
        plist = _param_list(params)
        if not plist:
            raise ParameterError("a batch needs at least one sample")
        if lattices is None:
            check_memory(max(p.L for p in plist), len(plist))
        self.params = plist
        p0 = plist[0]
        if current() is None:
            init(p0.arch, p0.threads, p0.precision)
        elif current()["precision"] != p0.precision:
            raise ParameterError(
                f"parameter 'precision' = {p0.precision!r} differs from the running Taichi runtime "
                f"({current()['precision']!r}); call taichi_shrink.init(precision={p0.precision!r}) first")
        self.lattices = list(lattices) if lattices is not None else [build_lattice(p) for p in plist]
        self.specs = []
        for p, lat in zip(plist, self.lattices):
            eps_th, theta_th = draw_thresholds(lat.n_beams, p)
            self.specs.append(SampleSpec(p, lat, eps_th, theta_th))
        self.model = assemble(self.specs)
        switches = (p0.dt, p0.integrator, p0.tension_only, p0.contacts)
        if engine is None:
            self.engine = Engine(self.model, *switches, serial=serial, team=team)
        elif engine.fits(Engine.counts(self.model), *switches, serial=serial, team=team):
            engine.load(self.model)
            self.engine = engine
        else:
            raise ParameterError("the engine given does not fit this batch (other field shapes, time step, "
                                 "integrator, switches or team threads); build a new one (engine=None)")
        w = self.model.omega_max() * p0.dt
        gamma_dt = float(np.max(self.model.polygon_gamma, initial=0.0)) * p0.dt
        bound, needs = stable_omega_dt(p0.integrator, gamma_dt)
        if w > bound:
            log.warning("omega_max * dt = %.2f exceeds %s (omega_max: an upper bound of the highest "
                        "frequency, 1.6-1.8 times it; %s); the integration may be unstable: reduce dt "
                        "(now %g s)", w, f"{bound:.3g}", needs, p0.dt)
        if p0.protocol == "rate" and p0.record_every < p0.strain_rate * p0.dt:
            log.warning("parameter 'record_every' = %g is below the strain of one time step (strain_rate*dt = "
                        "%g): the run file's history gets a row every step", p0.record_every,
                        p0.strain_rate * p0.dt)
        if p0.elastic_speedup > 1 and len(plist) > 1 and p0.protocol == "rate":
            log.warning("elastic_speedup = %g in a batch of %d: the fast-forward ends for all samples at "
                        "once, so each sample's result differs (within the quasi-static tolerance) from "
                        "its result alone", p0.elastic_speedup, len(plist))
        self.n = 0           #: time steps done
        self.strain = 0.0    #: imposed strain now

    # ----------------------------------------------------------------- state
    def sample_state(self, s: int = 0) -> SimpleNamespace:
        """State of sample ``s`` as numpy arrays (displacement (N,2) [cm], rotation (N,)
        [rad], broken (B,) bool, beam_strain (B,) NaN where broken, broken_fraction)."""
        m = self.model
        a, b = m.polygon_offset[s], m.polygon_offset[s + 1]
        c, d = m.beam_offset[s], m.beam_offset[s + 1]
        q, eps_b, theta, broken_at = self.engine.sample(self.strain)
        q = q[a:b]
        broken = np.isfinite(broken_at[c:d])
        bs = np.where(broken, np.nan, eps_b[c:d])
        return SimpleNamespace(strain=self.strain, step=self.n, displacement=q[:, :2].copy(),
                               rotation=q[:, 2].copy(), broken=broken, beam_strain=bs,
                               beam_theta=np.where(broken, np.nan, theta[c:d]),
                               broken_fraction=float(broken.mean()) if broken.size else 0.0)

    def _check(self) -> None:
        bad = self.engine.bad_samples(self.params[0].max_displacement)
        if bad.size:
            s = int(bad[0])
            p = self.params[s]
            q = self.engine.get_q(0)[self.model.polygon_offset[s]:self.model.polygon_offset[s + 1]]
            finite = np.all(np.isfinite(q))
            what = ("non-finite displacements" if not finite else
                    f"a displacement of {np.hypot(q[:, 0], q[:, 1]).max():.3g} l (limit max_displacement = "
                    f"{p.max_displacement:g} l) or a rotation beyond 1 rad")
            gamma = float(self.model.polygon_gamma[self.model.polygon_offset[s]])
            raise NumericalInstabilityError(
                f"numerical instability at strain {self.strain:.6g} (step {self.n}) in the sample with "
                f"seed={p.seed}, delta={p.delta:g}: {what}. Likely cause: the time step dt = {p.dt:g} s is "
                f"too large (omega_max*dt = {self.model.omega_max() * p.dt:.2f}, an upper bound; "
                f"{stable_omega_dt(p.integrator, gamma * p.dt)[1]}) or the damping is off (zeta = {p.zeta:g}, "
                f"gamma*dt = {gamma * p.dt:.2g}). "
                f"Reduce dt or check zeta; no run file was written.")

    def _close_observers(self, failed: bool = False) -> None:
        """Close every observer of the run; after a failed run, an observer that cannot
        close is logged and the others are still closed (the run's own error goes on)."""
        for obs in self._observers:
            try:
                obs.close()
            except Exception as exc:  # noqa: BLE001 -- the run's own error matters more
                if not failed:
                    raise
                log.warning("closing %s after the run stopped: %s", type(obs).__name__, exc)

    # ----------------------------------------------------------------- run
    def run(self, until: float | None = None, *, observers: Iterable[Observer] = (),
            snapshot_at: Sequence[float] = (), progress: bool = False,
            checkpoint: str | Path | None = None, checkpoint_every: float | None = None,
            resume: bool = False) -> list[RunResult]:
        """Load the layer to strain ``until`` (default: the ``until`` parameter).

        ``observers`` get the state of sample 0 at the strains they ask for;
        ``snapshot_at`` strains store the full state (every sample) in the run files.
        With ``checkpoint``, the whole state is saved there (atomically) every
        ``checkpoint_every`` of strain (default until/10); with ``resume`` a run
        continues from that file if it exists, with a result bit-identical to an
        uninterrupted run. The checkpoint is removed when the run completes.
        """
        p0 = self.params[0]
        until = p0.until if until is None else float(until)
        snaps = _check_run_options(until, snapshot_at, observers, checkpoint, checkpoint_every)
        self._until = until
        self._observers = list(observers)
        self._ckpt = Path(checkpoint) if checkpoint is not None else None
        self._ckpt_every = checkpoint_every or until / 10.0
        rs = self._rs = SimpleNamespace(hist=[], snap_rows=[], snap_targets=[], snaps=snaps, next_record=0.0,
                                        rec_k=0, next_ckpt=self._ckpt_every, relax_k=0, resumed=[])
        # strains reached in the relax protocol are k * relax_step: compare with a tolerance
        self._tol = 1e-12 if p0.protocol == "relax" else 0.0
        if resume and self._ckpt is not None and self._ckpt.exists():
            self._load_checkpoint(self._ckpt)
            try:
                self._resume_observers()
            except BaseException:
                self._close_observers(failed=True)
                raise
        t_start = time.perf_counter()
        steps_at_start = self.n

        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
        prog = Progress(TextColumn("[bold]strain[/] {task.fields[strain]:.5f}"), BarColumn(),
                        TextColumn("broken {task.fields[broken]:.4f}"),
                        TextColumn("{task.fields[speed]:.3g} beam-steps/s"), TimeRemainingColumn(),
                        disable=not progress, transient=False, console=Console(stderr=True))
        task = prog.add_task("run", total=until, strain=self.strain, broken=0.0, speed=0.0)
        nb_total = max(self.model.n_beams, 1)

        def show() -> None:
            if not progress:
                return
            el = time.perf_counter() - t_start
            prog.update(task, completed=self.strain, strain=self.strain,
                        broken=self.engine.broken_counts().sum() / nb_total,
                        speed=(self.n - steps_at_start) * self.model.n_beams / max(el, 1e-9))

        try:
            with prog:
                if not rs.hist:
                    self._record()
                    self._after_chunk()
                if p0.protocol == "rate":
                    self._run_rate(until, show)
                else:
                    self._run_relax(until, show)
                if rs.hist[-1][0] != self.n:
                    self._record()
        except BaseException:
            # an interrupt or an instability: the observers still finish what they hold (a
            # movie of the frames so far is a whole, playable file; no temporary is left)
            self._close_observers(failed=True)
            raise
        self._close_observers()
        wall = time.perf_counter() - t_start
        results = self._results(rs.hist, rs.snap_rows, wall)
        for r in results:
            r.first_step = steps_at_start
        if self._ckpt is not None and self._ckpt.exists():
            self._ckpt.unlink()
        return results

    def _record(self) -> None:
        """One history row: step, time, strain, broken count and kinetic energy per sample."""
        self._rs.hist.append([self.n, self.n * self.params[0].dt, self.strain,
                              self.engine.broken_counts(), self.engine.kinetic_energy()])

    def _after_chunk(self) -> None:
        rs = self._rs
        self._check()
        if rs.next_record <= self.strain + self._tol:
            rs.rec_k, rs.next_record = _next_record(self.strain + self._tol, self.params[0].record_every,
                                                    rs.rec_k)
        for obs in self._observers:
            while obs.next_strain() <= self.strain:
                obs.update(self.sample_state(0))
        while rs.snaps and rs.snaps[0] <= self.strain + self._tol:
            rs.snap_targets.append(rs.snaps.pop(0))
            rs.snap_rows.append((self.strain, [self.sample_state(s) for s in range(self.model.n_samples)]))
        if self._ckpt is not None and self.strain >= rs.next_ckpt - self._tol and self.strain < self._until:
            self._save_checkpoint(self._ckpt)
            while rs.next_ckpt <= self.strain + self._tol:
                rs.next_ckpt += self._ckpt_every

    def _run_rate(self, until: float, show) -> None:
        """eps_n = base + n * inc. Normally base = 0 and inc = strain_rate * dt; during a
        fast-forwarded elastic stage inc is elastic_speedup times larger (one segment,
        ended for good at the first chunk whose largest criterion reaches elastic_below)."""
        p0, rs = self.params[0], self._rs
        per_step = p0.strain_rate * p0.dt
        if not hasattr(rs, "seg"):
            fast = p0.elastic_speedup > 1.0 and self.n == 0
            rs.seg = (0.0, per_step * (p0.elastic_speedup if fast else 1.0), fast)
        self.engine.take_max_criterion()

        def first_step(target: float) -> int:
            base, inc, _ = rs.seg
            n = max(int(math.ceil((target - base) / inc)), self.n)
            while n > self.n and base + (n - 1) * inc >= target:
                n -= 1
            while base + n * inc < target:
                n += 1
            return n

        while self.strain < until:
            targets = [first_step(until), self.n + p0.check_every, first_step(rs.next_record)]
            targets += [first_step(o.next_strain()) for o in self._observers if math.isfinite(o.next_strain())]
            if rs.snaps:
                targets.append(first_step(rs.snaps[0]))
            if self._ckpt is not None:
                targets.append(first_step(rs.next_ckpt))
            n_to = max(min(targets), self.n + 1)
            base, inc, fast = rs.seg
            # the fast stage ends once the largest criterion reaches elastic_below: no beam
            # below it may be skipped
            self.engine.surely_below = p0.elastic_below if fast else 1.0
            self.engine.advance(self.n, n_to - self.n, inc, base)
            self.n = n_to
            self.strain = base + self.n * inc
            if fast and (self.engine.take_max_criterion() >= p0.elastic_below or self.engine.total_broken() > 0):
                # back to the real rate: continue eps linearly from here
                rs.seg = (self.strain - self.n * per_step, per_step, False)
                log.debug("elastic stage fast-forwarded up to strain %.6g (step %d)", self.strain, self.n)
            if self.strain >= rs.next_record:
                self._record()
            self._after_chunk()
            show()

    def _run_relax(self, until: float, show) -> None:
        p0, rs = self.params[0], self._rs
        n_inc = int(math.ceil(until / p0.relax_step - 1e-9))
        m = self.model
        free = [int(m.polygon_free[m.polygon_offset[s]:m.polygon_offset[s + 1]].sum()) for s in range(m.n_samples)]
        tol = np.array([p0.relax_tol * max(f, 1) * p.D_s * p0.relax_step ** 2 / 2.0
                        for f, p in zip(free, self.params)])
        while rs.relax_k < n_inc:
            k = rs.relax_k + 1
            self.strain = min(k * p0.relax_step, until)
            spent = 0
            while True:
                count = min(p0.check_every, p0.relax_max_steps - spent)
                self.engine.advance(self.n, count, 0.0, self.strain)
                self.n += count
                spent += count
                self._check()
                ke = self.engine.kinetic_energy()
                if np.all(ke < tol) and spent >= 2 * p0.check_every:
                    break
                if spent >= p0.relax_max_steps:
                    log.warning("strain %.5g: not relaxed after relax_max_steps = %d steps (kinetic energy %.3g erg)",
                                self.strain, p0.relax_max_steps, float(ke.max()))
                    break
            rs.relax_k = k
            if self.strain >= rs.next_record - self._tol or k == n_inc:
                self._record()
            self._after_chunk()
            show()

    # ----------------------------------------------------------------- checkpoints
    def _save_checkpoint(self, path: Path) -> None:
        """Write the whole evolving state to ``path`` (:func:`read_checkpoint`), atomically."""
        e, rs = self.engine, self._rs
        arrays = e.state_arrays()           # in the model's order, whatever the engine stores
        meta = {"format": CHECKPOINT_FORMAT, "params": [p.to_json() for p in self.params], "n": self.n,
                "strain": self.strain, "until": self._until, "snaps": rs.snaps, "snap_targets": rs.snap_targets,
                "next_record": rs.next_record, "rec_k": rs.rec_k, "seg": getattr(rs, "seg", None),
                "next_ckpt": rs.next_ckpt, "relax_k": rs.relax_k, "resumed": rs.resumed, "snap_rows": []}
        # history rows: step, time, strain, broken counts (S,), kinetic energies (S,)
        for k, name in enumerate(_HIST_COLUMNS):
            arrays[f"hist_{name}"] = np.array([h[k] for h in rs.hist])
        for k, (strain, states) in enumerate(rs.snap_rows):
            row = []
            for s, state in enumerate(states):
                scalars, names = {}, []
                for name, value in vars(state).items():
                    if isinstance(value, np.ndarray):
                        arrays[f"snap{k}_{s}_{name}"] = value
                        names.append(name)
                    else:
                        scalars[name] = value
                row.append({"scalars": scalars, "arrays": names})
            meta["snap_rows"].append([strain, row])
        arrays["meta_json"] = np.frombuffer(json.dumps(meta, default=_plain).encode(), dtype=np.uint8)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, hidden=True) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        log.debug("checkpoint at strain %.6g written to %s", self.strain, path)

    def _load_checkpoint(self, path: Path) -> None:
        from .errors import InputFileError
        meta, arrays = read_checkpoint(path)
        if meta["params"] != [p.to_json() for p in self.params] or meta["until"] != self._until:
            raise InputFileError(f"checkpoint {str(path)!r} belongs to other parameters; remove it to "
                                 f"start the run afresh")
        try:
            self.engine.set_state_arrays(arrays)
            hist = [[int(row[0]), *row[1:]] for row in
                    zip(*(arrays[f"hist_{name}"] for name in _HIST_COLUMNS))]
            snap_rows = [(strain, [SimpleNamespace(**state["scalars"],
                                                   **{n: arrays[f"snap{k}_{s}_{n}"] for n in state["arrays"]})
                                   for s, state in enumerate(row)])
                         for k, (strain, row) in enumerate(meta["snap_rows"])]
        except (KeyError, ValueError, IndexError, TypeError) as exc:
            raise InputFileError(f"checkpoint {str(path)!r} does not hold this run's state ({exc}); remove "
                                 f"it to start the run afresh") from None
        self.n, self.strain = meta["n"], meta["strain"]
        rs = self._rs
        rs.hist, rs.snap_rows, rs.snaps, rs.snap_targets = hist, snap_rows, meta["snaps"], meta["snap_targets"]
        rs.next_record, rs.next_ckpt, rs.relax_k = meta["next_record"], meta["next_ckpt"], meta["relax_k"]
        rs.rec_k = meta["rec_k"]
        rs.resumed = [*meta["resumed"], self.strain]
        if meta["seg"] is not None:
            rs.seg = tuple(meta["seg"])
        log.info("resuming from %s at strain %.6g (step %d)", path, self.strain, self.n)

    def _resume_observers(self) -> None:
        """After a checkpoint is loaded: hand each observer the states of the snapshot
        strains passed (:class:`Observer`), or refuse one that wants a state the run has
        passed and cannot have."""
        rs = self._rs
        states = {t: row[1][0] for t, row in zip(rs.snap_targets, rs.snap_rows)}
        for obs in self._observers:
            if hasattr(obs, "resume"):
                obs.resume(self.strain, states)
            elif obs.next_strain() <= self.strain + self._tol:
                raise ParameterError(f"{type(obs).__name__} asks for the state at strain {obs.next_strain():.6g}, "
                                     f"which the run resumed at strain {self.strain:.6g} has passed")

    @staticmethod
    def checkpoint_strain(path: str | Path) -> float:
        """The strain a checkpoint file holds the state of (InputFileError: unreadable)."""
        return float(read_checkpoint(path)[0]["strain"])

    def _results(self, hist, snap_rows, wall) -> list[RunResult]:
        m = self.model
        broken_at, broken_step = self.engine.broken()
        ver = versions()
        out = []
        steps = np.array([h[0] for h in hist], dtype=np.int64)
        for s, spec in enumerate(self.specs):
            lat, p = spec.lattice, spec.params
            c, d = m.beam_offset[s], m.beam_offset[s + 1]
            a, b = m.polygon_offset[s], m.polygon_offset[s + 1]
            nb = max(lat.n_beams, 1)
            broken = np.array([h[3][s] for h in hist], dtype=np.int64)
            params_json = p.to_dict(physical_only=True) | ver
            if p.seeds is not None:
                params_json["seeds"] = str(p.seeds)
            history = {"step": steps, "time": np.array([h[1] for h in hist]),
                       "strain": np.array([h[2] for h in hist]), "broken": broken,
                       "broken_fraction": broken / nb,
                       "kinetic_energy": np.array([h[4][s] for h in hist])}
            snapshots = {}
            if snap_rows:
                snapshots = {"strain": np.array([r[0] for r in snap_rows]),
                             "displacement": np.stack([r[1][s].displacement for r in snap_rows]),
                             "rotation": np.stack([r[1][s].rotation for r in snap_rows]),
                             "beam_strain": np.stack([r[1][s].beam_strain for r in snap_rows])}
            data = RunData(
                params=params_json,
                lattice={"seeds": lat.seeds, "area": lat.polygon_area, "centroid": lat.polygon_centroid,
                         "mass": m.polygon_mass[a:b], "inertia": m.polygon_inertia[a:b],
                         "radius": lat.polygon_radius, "boundary": lat.polygon_boundary,
                         "vert_offset": lat.polygon_vert_offset, "verts": lat.polygon_verts},
                beams={"i": lat.beam_i, "j": lat.beam_j, "edge": lat.beam_edge, "l0": lat.beam_l0,
                       "eps_th": spec.eps_th, "theta_th": spec.theta_th,
                       "broken_at": broken_at[c:d].astype(np.float64),
                       "broken_step": broken_step[c:d].astype(np.int64)},
                history=history, snapshots=snapshots,
                attrs={"arch": p.arch, "final_strain": float(self.strain), "steps": int(self.n)}
                | ({"resumed_at": np.array(self._rs.resumed, dtype=np.float64)} if self._rs.resumed else {}))
            out.append(RunResult(data=data, steps=self.n, wall_time=wall))
        return out


#: engines of earlier simulate_batch calls in this Taichi runtime, newest first: a later
#: call whose batch fits one (Engine.fits) runs on it instead of building a new engine and
#: loading its kernels, and Taichi, which frees fields only when the runtime restarts,
#: keeps no new fields. The result is the same (Engine.load).
_ENGINES: list[Engine] = []
#: most engines kept
ENGINES_KEPT = 4


def _reusable_engine(p0: Params, counts: tuple[int, int, int, int], serial: bool | None,
                     team: int | None) -> Engine | None:
    """An engine of an earlier call that a batch of ``counts`` with ``p0``'s numerics
    fits, or None; forgets the engines of an earlier Taichi runtime."""
    _ENGINES[:] = [e for e in _ENGINES if e.alive()]
    for e in _ENGINES:
        if e.fits(counts, p0.dt, p0.integrator, p0.tension_only, p0.contacts, serial=serial, team=team):
            return e
    return None


def _keep_engine(engine: Engine) -> None:
    if engine in _ENGINES:
        _ENGINES.remove(engine)
    _ENGINES.insert(0, engine)
    del _ENGINES[ENGINES_KEPT:]


def simulate_batch(params: Sequence[Params], outs: Sequence[str | Path | None] | None = None, *,
                   observers: Iterable[Observer] = (), snapshot_at: Sequence[float] = (),
                   progress: bool = False, serial: bool | None = None,
                   checkpoint: str | Path | None = None, checkpoint_every: float | None = None,
                   resume: bool = False, team: int | None = None) -> list[RunResult]:
    """Run several samples as one system; write each to its run file (if given).

    ``checkpoint``, ``checkpoint_every`` (strain) and ``resume``: see :meth:`Simulation.run`;
    ``serial``, ``team``: see :class:`Simulation` (the result does not depend on them).
    The batch runs on the engine of an earlier call where it fits (same field shapes and
    numerics, same Taichi runtime), else on a new one; the result is the same.
    """
    params = _param_list(params)
    if params:          # before a lattice is built or Taichi starts
        _check_run_options(params[0].until, snapshot_at, observers, checkpoint, checkpoint_every)
    outs = list(outs) if outs is not None else [None] * len(params)
    if len(outs) != len(params):
        raise ParameterError(f"{len(params)} samples but {len(outs)} output files")
    for o in outs:
        if o is not None:
            check_run_path(o)
    params = list(params)
    if not params:
        raise ParameterError("a batch needs at least one sample")
    check_memory(max(p.L for p in params), len(params))
    lattices = [build_lattice(p) for p in params]
    engine = _reusable_engine(params[0], Engine.counts_of(lattices), serial, team)
    sim = Simulation(params, lattices, serial=serial, team=team, engine=engine)
    _keep_engine(sim.engine)
    results = sim.run(observers=observers, snapshot_at=snapshot_at, progress=progress,
                      checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=resume)
    for r, o in zip(results, outs):
        if o is not None:
            r.path = write_run(o, r.data)
            r.data.path = str(r.path)
    return results


def simulate(params: Params, out: str | Path | None = None, *, observers: Iterable[Observer] = (),
             snapshot_at: Sequence[float] = (), progress: bool = False,
             serial: bool | None = None, checkpoint: str | Path | None = None,
             checkpoint_every: float | None = None, resume: bool = False,
             team: int | None = None) -> RunResult:
    """Run one sample (a batch of one) and write its run file to ``out`` (if given)."""
    if not isinstance(params, Params):
        raise ParameterError(f"parameter 'params' = {params!r:.200} must be a taichi_shrink.Params (from a dict "
                             f"of values: Params(**values); several samples: simulate_batch)")
    return simulate_batch([params], [out], observers=observers, snapshot_at=snapshot_at,
                          progress=progress, serial=serial, checkpoint=checkpoint,
                          checkpoint_every=checkpoint_every, resume=resume, team=team)[0]
