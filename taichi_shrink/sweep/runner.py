"""Run a sweep: local worker processes or a Dask cluster, resumable, one file per run.

How a sweep runs (:func:`run_sweep`)
------------------------------------
1. The folder is checked (:func:`~taichi_shrink.sweep.spec.check_directory`) and, for
   ``scheduler=...``, the Dask scheduler is reached — before anything is written.
2. The manifest is written; claims left by dead processes are removed.
3. Every run whose file is complete and valid (``read_run`` succeeds, the parameters
   match, the final strain is reached) is skipped. The runs are cut, in order, into
   **batches** of up to ``batch`` runs that share the loading and numerics parameters
   (:data:`~taichi_shrink.engine.model.BATCH_SHARED`); the unfinished runs of a batch are
   simulated together as one system by :func:`~taichi_shrink.simulation.simulate_batch`
   in a worker. The batches are recorded in the manifest.

   Batch dependence: with protocol ``rate`` and ``elastic_speedup > 1`` the fast-forward
   of the elastic stage ends for a whole batch at once, so a run's result depends on the
   other runs of its batch (:func:`batch_dependent`). Then the batches of the first
   invocation are kept on every resume, and a batch with some runs missing is simulated
   whole again (only the missing files are written), so a resumed sweep writes exactly
   what the uninterrupted one would. Such a run is repeated exactly by
   ``simulate_batch`` of its batch; ``--batch 1`` or ``--elastic-speedup 1`` make every
   run repeatable alone with ``taichi-shrink run``. Otherwise every run's result is the
   one it gets alone, and the batches may change between invocations.
4. Before a batch is sent out, each of its runs is **claimed**: a file
   ``.claims/<run>.claim`` created with ``O_CREAT | O_EXCL`` holding the host, process
   id and process start time of the sweep process. A run claimed by another live process
   is left to it (reported as busy); a claim whose process is gone (same host, process
   not alive or a different process under that id) is stale and is taken over. Stale
   claims are only removed under an ``flock`` of ``.claims/lock``, so two sweeps cannot
   both take one over. So one run is never computed by two sweeps at once, and it only
   ever has one file (its name is fixed by its parameters).
5. Workers return the run data; the sweep process writes each run file atomically
   (temporary file + rename, :func:`~taichi_shrink.runfile.write_run`). A ``kill -9``
   loses only the runs in flight; a half-written temporary file never counts as done
   and is removed when its run is claimed again.
6. A batch that fails is retried run by run, so one unstable sample does not take its
   batch with it; a run that fails alone is reported with its reason and its claim is
   released (the next invocation tries it again).

With ``checkpoint_every`` (a strain interval), each batch's state is saved under
``.checkpoints/`` during the run and a resumed sweep continues a killed batch from it,
bit-identically (:meth:`~taichi_shrink.simulation.Simulation.run`). With a Dask
scheduler this needs the folder on a file system the workers share.

Workers
-------
*Local* (default): a :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn``
start method; each worker process starts its own Taichi runtime (``init`` in the
initializer, ``threads`` CPU threads, default 1) and exits if the sweep process dies.
*Dask*: ``scheduler="tcp://host:8786"`` sends the batches as tasks to an existing
``distributed`` cluster (``pip install "taichi-shrink[dask]"``); each task starts Taichi
in its worker process if needed, and tasks in one worker process take turns (Taichi is
not thread-safe), so run workers with ``--nthreads 1``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import fcntl
import hashlib
import json
import logging
import math
import multiprocessing
import os
import socket
import sys
import threading
import time
from collections import deque
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ..errors import InputFileError, NewerFormatError, ParameterError, TaichiShrinkError
from ..params import Params, check_path
from ..runtime import cores
from .spec import RunSpec, SweepSpec, check_directory, write_manifest

__all__ = ["run_sweep", "SweepSummary", "run_chunk", "run_is_complete", "make_chunks", "batch_dependent", "Claims",
           "CLAIMS", "CHECKPOINTS", "DEFAULT_BATCH", "default_workers"]

log = logging.getLogger(__name__)

#: sub-folders of a sweep folder
CLAIMS = ".claims"
CHECKPOINTS = ".checkpoints"
#: runs simulated together in one worker by default
DEFAULT_BATCH = 4


def default_workers() -> int:
    """The number of CPU cores this process may use."""
    return cores()


# ------------------------------------------------------------------- results
@dataclass
class SweepSummary:
    """What one invocation of a sweep did."""

    directory: Path
    total: int                                   #: runs in the sweep
    done: list[str] = field(default_factory=list)       #: computed now
    skipped: list[str] = field(default_factory=list)    #: complete before
    failed: dict[str, str] = field(default_factory=dict)  #: run -> reason
    busy: dict[str, str] = field(default_factory=dict)    #: run -> who holds its claim
    wall_time: float = 0.0                       #: seconds of this invocation
    cpu_time: float = 0.0                        #: worker CPU seconds of the runs done
    resumed: int = 0                             #: chunks continued from a checkpoint

    @property
    def ok(self) -> bool:
        """True when every run of the sweep has its file."""
        return not self.failed and not self.busy and len(self.done) + len(self.skipped) == self.total

    @property
    def cpu_per_run(self) -> float:
        """Mean worker CPU seconds per run done now (NaN if none)."""
        return self.cpu_time / len(self.done) if self.done else math.nan

    def lines(self) -> list[str]:
        """The summary as log lines."""
        out = [f"sweep {self.directory}: {self.total} runs — {len(self.done)} done, "
               f"{len(self.skipped)} skipped (complete before), {len(self.failed)} failed"
               + (f", {len(self.busy)} left to other processes" if self.busy else "")
               + f" ({_hms(self.wall_time)})"]
        if self.done:
            out.append(f"cost: {self.cpu_per_run:.3g} CPU-s per run (worker CPU time; {len(self.done)} runs, "
                       f"{self.cpu_time / 3600:.3g} CPU-h)")
        for name, why in self.failed.items():
            out.append(f"failed {name}: {why}")
        for name, who in self.busy.items():
            out.append(f"busy   {name}: {who}")
        return out


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


# ----------------------------------------------------------------- validity
def run_is_complete(path: str | Path, params: Params) -> tuple[bool, str]:
    """(True, "") if ``path`` is a complete, readable run file of ``params``; else
    (False, why)."""
    from ..runfile import read_run
    p = Path(path)
    if not p.exists():
        return False, "no file"
    try:
        data = read_run(p, snapshots=False)
    except NewerFormatError as exc:    # a newer taichi-shrink's run: never overwritten
        raise NewerFormatError(f"{exc}; the sweep stops rather than redo it with this version") from None
    except InputFileError as exc:
        return False, str(exc)
    want = params.to_dict(physical_only=True)
    for k, v in want.items():
        have = data.params.get(k)
        if json.dumps(have) != json.dumps(v):
            return False, f"run file {str(p)!r} has {k} = {have!r}, the sweep wants {v!r}"
    if not data.final_strain >= params.until * (1 - 1e-9):
        return False, f"run file {str(p)!r} ends at strain {data.final_strain:g} < until = {params.until:g}"
    return True, ""


# -------------------------------------------------------------------- chunks
def make_chunks(runs: Sequence[RunSpec], batch: int) -> list[list[RunSpec]]:
    """Cut the runs, in order, into chunks of up to ``batch`` runs that can share one
    batch (equal :data:`BATCH_SHARED` parameters)."""
    from ..engine.model import BATCH_SHARED
    groups: dict[tuple, list[RunSpec]] = {}
    for r in runs:
        key = tuple(json.dumps(getattr(r.params, k)) for k in BATCH_SHARED)
        groups.setdefault(key, []).append(r)
    return [g[i:i + batch] for g in groups.values() for i in range(0, len(g), batch)]


def _checkpoint_path(directory: Path, chunk: Sequence[RunSpec]) -> Path:
    h = hashlib.sha1("\n".join(r.name for r in chunk).encode()).hexdigest()[:12]
    return directory / CHECKPOINTS / f"{Path(chunk[0].name).stem}+{len(chunk)}-{h}.npz"


# -------------------------------------------------------------------- claims
def _proc_start(pid: int) -> str | None:
    """Start time of process ``pid`` (clock ticks since boot) from /proc, or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            stat = fh.read().decode(errors="replace")
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _alive(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    if start is not None:
        now = _proc_start(pid)
        if now is not None and now != start:
            return False        # the id now belongs to another process
    return True


class Claims:
    """Claims on runs of one sweep folder, held by this process (see the module docstring)."""

    def __init__(self, directory: str | Path) -> None:
        self.dir = Path(directory) / CLAIMS
        self.host = socket.gethostname()
        self.pid = os.getpid()
        self.start = _proc_start(self.pid)
        self.token = f"{self.host}:{self.pid}:{self.start}:{time.time_ns()}"
        self.mine: set[str] = set()

    def path(self, name: str) -> Path:
        return self.dir / f"{name}.claim"

    @contextlib.contextmanager
    def _locked(self):
        self.dir.mkdir(parents=True, exist_ok=True)
        with open(self.dir / "lock", "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def _read(self, path: Path) -> dict[str, Any] | None:
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def _stale(self, holder: dict[str, Any] | None, path: Path) -> bool:
        if holder is None:
            # unreadable: a claim being written right now, or debris of a crash
            try:
                return time.time() - path.stat().st_mtime > 60
            except OSError:
                return True
        if holder.get("token") == self.token:
            return False
        if holder.get("host") != self.host:
            return False          # cannot tell: another machine's process
        pid = int(holder.get("pid", -1))
        if pid == self.pid:
            return True           # an earlier sweep of this same process, which is over
        return not _alive(pid, holder.get("start"))

    @staticmethod
    def describe(holder: dict[str, Any] | None, path: Path) -> str:
        if holder is None:
            return f"claimed ({path} cannot be read)"
        return (f"claimed by process {holder.get('pid')} on {holder.get('host')} since "
                f"{holder.get('since', '?')} ({path}; delete it if that process is gone)")

    def acquire(self, name: str) -> str | None:
        """Claim run ``name``: None when this process holds it now, else who does."""
        if name in self.mine:
            return None
        p = self.path(name)
        with self._locked():
            if p.exists():
                holder = self._read(p)
                if not self._stale(holder, p):
                    return self.describe(holder, p)
                log.info("removing stale claim %s (%s)", p, self.describe(holder, p))
                p.unlink(missing_ok=True)
            try:
                fd = os.open(p, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                return self.describe(self._read(p), p)
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump({"host": self.host, "pid": self.pid, "start": self.start, "token": self.token,
                           "since": time.strftime("%Y-%m-%d %H:%M:%S")}, fh)
        self.mine.add(name)
        return None

    def release(self, name: str) -> None:
        if name in self.mine:
            p = self.path(name)
            holder = self._read(p)
            if holder is not None and holder.get("token") == self.token:
                p.unlink(missing_ok=True)
            self.mine.discard(name)

    def release_all(self) -> None:
        for name in list(self.mine):
            self.release(name)

    def clear_stale(self) -> int:
        """Remove the claims of dead processes; returns how many."""
        if not self.dir.is_dir():
            return 0
        n = 0
        with self._locked():
            for p in self.dir.glob("*.claim"):
                holder = self._read(p)
                if self._stale(holder, p):
                    p.unlink(missing_ok=True)
                    n += 1
        if n:
            log.info("removed %d stale claim%s of dead sweep processes in %s", n, "s" if n > 1 else "", self.dir)
        return n

    def cleanup(self) -> None:
        """Remove the claims folder if nothing is left in it but the lock."""
        try:
            if self.dir.is_dir() and not any(self.dir.glob("*.claim")):
                (self.dir / "lock").unlink(missing_ok=True)
                self.dir.rmdir()
        except OSError:
            pass


# -------------------------------------------------------------- worker side
_TAICHI_LOCK = threading.Lock()
_CHUNKS_RUN = 0     # chunks this process has simulated
_ENGINE = None      # the engine of the last chunk, for the next one that fits it
_QUIET = False      # a local worker: keep Taichi's stdout lines off the terminal


def _watch_parent(ppid: int) -> None:
    while True:
        time.sleep(1.0)
        if os.getppid() != ppid:
            os._exit(1)


def _worker_init(arch: str, threads: int, precision: str, ppid: int) -> None:
    """Initializer of a local worker process: quiet logs, its own Taichi runtime, and an
    exit when the sweep process that started it is gone (``kill -9``)."""
    threading.Thread(target=_watch_parent, args=(ppid,), daemon=True).start()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s worker %(process)d %(name)s: %(message)s")
    from ..runtime import init
    global _QUIET
    _QUIET = True
    with _stdout_to_devnull():
        init(arch, threads, precision)


@contextlib.contextmanager
def _stdout_to_devnull():
    """Point file descriptor 1 at /dev/null (Taichi prints "Starting on arch=..." there
    from C++, which would break the sweep's progress display)."""
    sys.stdout.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    saved = os.dup(1)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def run_chunk(params: Sequence[Params], checkpoint: str | None = None,
              checkpoint_every: float | None = None, team: int = 1) -> dict[str, Any]:
    """Simulate ``params`` as one batch in this process (a worker task).

    ``team``: threads of the team kernel (local workers share the cores out; a Dask
    worker, one per core by convention, uses one).

    A batch that fits the engine of this process's previous batch (same sizes and
    numerics: :meth:`~taichi_shrink.engine.Engine.fits`, as the runs of a sweep at one L
    do) runs on it, with its kernels already compiled; otherwise the Taichi runtime is
    restarted first (Taichi never frees fields, so a long-lived worker would grow by
    every engine it built) and a new engine built. Either way the result is the same.

    Returns ``data`` (one :class:`~taichi_shrink.runfile.RunData` per run, not written),
    ``wall`` and ``cpu`` seconds (lattices, a runtime restart and the engine included),
    ``steps``, ``worker`` (host:pid) and ``resumed`` (True if continued from the
    checkpoint).
    """
    global _CHUNKS_RUN, _ENGINE
    from ..engine import Engine
    from ..lattice import build_lattice
    from ..runtime import current, init
    from ..simulation import Simulation
    params = list(params)
    p0 = params[0]
    with _TAICHI_LOCK:
        t0, c0 = time.perf_counter(), time.process_time()
        lattices = [build_lattice(p) for p in params]
        counts = Engine.counts_of(lattices)
        state = current() or {}
        engine = _ENGINE
        if engine is not None and not (
                (state.get("arch"), state.get("precision")) == (p0.arch, p0.precision)
                and state.get("threads") == (p0.threads or cores())
                and engine.fits(counts, p0.dt, p0.integrator, p0.tension_only, p0.contacts, team=team)):
            engine = None
        if engine is None:
            _ENGINE = None
            with _stdout_to_devnull() if _QUIET else contextlib.nullcontext():
                init(p0.arch, p0.threads, p0.precision, force=_CHUNKS_RUN > 0)
        _CHUNKS_RUN += 1
        resumed = checkpoint is not None and Path(checkpoint).exists()
        kw = {}
        if checkpoint is not None:
            kw = dict(checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=True)

        def simulate() -> list:
            global _ENGINE
            sim = Simulation(params, lattices, team=team, engine=_ENGINE)
            _ENGINE = sim.engine
            return sim.run(**kw)

        try:
            results = simulate()
        except InputFileError:
            if not resumed:
                raise
            # a checkpoint of other runs or a damaged one: start afresh
            log.warning("checkpoint %s cannot be used; starting the batch afresh", checkpoint)
            Path(checkpoint).unlink(missing_ok=True)
            resumed = False
            results = simulate()
        return {"data": [r.data for r in results], "wall": time.perf_counter() - t0,
                "cpu": time.process_time() - c0, "steps": results[0].steps,
                "worker": f"{socket.gethostname()}:{os.getpid()}", "resumed": resumed}


# ------------------------------------------------------------------ backends
class _LocalBackend:
    kind = "local"

    def __init__(self, workers: int, arch: str, threads: int, precision: str) -> None:
        self.slots = workers
        self._args = (arch, threads, precision, os.getpid())
        #: team-kernel threads per worker: the cores shared out (spinning threads must
        #: not outnumber the cores)
        self.team = max(1, cores() // max(1, workers))
        # the workers' Taichi banner and info lines would break the progress display
        os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
        self._new()

    def _new(self) -> None:
        self.ex = cf.ProcessPoolExecutor(max_workers=self.slots, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_worker_init, initargs=self._args)

    def describe(self) -> str:
        return f"{self.slots} local worker process{'es' if self.slots > 1 else ''}"

    def submit(self, *args):
        try:
            return self.ex.submit(run_chunk, *args, self.team)
        except BrokenProcessPool:
            log.warning("a worker process died; starting new workers")
            self.ex.shutdown(wait=False, cancel_futures=True)
            self._new()
            return self.ex.submit(run_chunk, *args, self.team)

    def wait(self, futures, timeout: float):
        done, _ = cf.wait(futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return done

    def close(self, abort: bool = False) -> None:
        if abort:
            procs = list(getattr(self.ex, "_processes", {}).values())
            self.ex.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                with contextlib.suppress(Exception):
                    p.terminate()
        else:
            self.ex.shutdown(wait=True)


#: seconds beyond ``scheduler_timeout`` that the connection to a Dask scheduler may take in
#: all (the client's own timeout covers the TCP connect, not a peer that accepts the
#: connection and then never answers, or answers in another protocol)
CONNECT_MARGIN = 2.0

_CLIENT_CLASS = None


def _client_class(distributed):
    """A :class:`distributed.Client` that records itself in ``holder`` before it starts
    connecting, so that a client whose connection failed or timed out can be closed at
    once (made lazily: ``distributed`` is an optional dependency)."""
    global _CLIENT_CLASS
    if _CLIENT_CLASS is None:
        class _SweepClient(distributed.Client):
            def __init__(self, *args, holder: list, **kwargs) -> None:
                holder.append(self)
                super().__init__(*args, **kwargs)
        _CLIENT_CLASS = _SweepClient
    return _CLIENT_CLASS


def _discard_client(client) -> None:
    """Close a half-built client now, quickly and quietly, and mark it closed, so that
    ``Client.__del__`` neither waits nor prints a traceback at exit (it closes a client
    unless its status is ``closed``; closing at interpreter exit, with the client's IO
    loop thread gone, times out after twice the connect timeout)."""
    with contextlib.suppress(BaseException):
        client.close(timeout=1)          # aborts a connection attempt still under way
    client.status = "closed"
    with contextlib.suppress(BaseException):
        client._loop_runner.stop(timeout=1)


class _DaskBackend:
    kind = "dask"

    def __init__(self, address: str, timeout: float) -> None:
        """Connect to the Dask scheduler at ``address`` within ``timeout`` seconds (plus
        :data:`CONNECT_MARGIN`), or raise :class:`ParameterError`: an unreachable or
        malformed address, and a peer that is not a Dask scheduler (one that never answers,
        or answers in another protocol) alike; no client is left behind then."""
        try:
            import distributed
        except ImportError:
            raise ParameterError(
                f"option '--scheduler' = {address!r} needs the Dask extra, which is not installed; "
                f"install it with: pip install \"taichi-shrink[dask]\" (or: pip install \"dask[distributed]\")") from None
        self._distributed = distributed
        self.address = address
        cls = _client_class(distributed)
        holder: list = []
        box: dict[str, Any] = {}

        def connect() -> None:
            try:
                client = cls(address, timeout=timeout, set_as_default=False, holder=holder)
                box["workers"] = client.scheduler_info().get("workers", {})
                box["client"] = client
            except BaseException as exc:  # noqa: BLE001 - reported by the thread that waits
                box["error"] = exc

        thread = threading.Thread(target=connect, name="dask-connect", daemon=True)
        try:
            thread.start()
            thread.join(timeout + CONNECT_MARGIN)
        except BaseException:
            for c in holder:
                _discard_client(c)
            raise
        if "client" not in box:
            exc = box.get("error")           # before the clients are closed, which ends the thread
            for c in holder:
                _discard_client(c)
            if exc is None:
                why = f"no Dask handshake within {timeout:g} s"
            elif isinstance(exc, (OSError, TimeoutError, ValueError)):
                text = str(exc).splitlines()[0] if str(exc) else "no answer"
                why = f"{type(exc).__name__}: {text}"
            else:
                why = f"the reply is not the Dask protocol ({type(exc).__name__})"
            log.debug("connecting to the Dask scheduler %s failed: %r", address, exc)
            raise ParameterError(
                f"option '--scheduler' = {address!r}: the Dask scheduler cannot be reached within "
                f"{timeout:g} s, or what answers there is not a Dask scheduler ({why}); start one "
                f"(dask scheduler; dask worker {address} --nthreads 1) or run with --workers N "
                f"instead; nothing was written") from None
        self.client = box["client"]
        workers = box["workers"]
        self.slots = max(1, len(workers))
        if not workers:
            log.warning("the Dask cluster at %s has no workers yet; tasks wait until one joins", address)

    def describe(self) -> str:
        return f"Dask cluster {self.address} ({self.slots} worker process{'es' if self.slots > 1 else ''})"

    def submit(self, *args):
        return self.client.submit(run_chunk, *args, pure=False)

    def wait(self, futures, timeout: float):
        # distributed.wait() wants a default client; this one is not (set_as_default=False)
        end = time.monotonic() + timeout
        while True:
            done = {f for f in futures if f.done()}
            if done or time.monotonic() >= end:
                return done
            time.sleep(0.05)

    def close(self, abort: bool = False) -> None:
        with contextlib.suppress(Exception):
            self.client.close()


def connect_scheduler(address: str, timeout: float = 10.0) -> _DaskBackend:
    """Connect to a Dask scheduler (raises :class:`ParameterError` if it cannot be reached)."""
    return _DaskBackend(address, timeout)


# ------------------------------------------------------------------ display
class _Display:
    """One progress bar for the sweep and a line per worker slot (rich, on a terminal);
    log lines otherwise."""

    def __init__(self, total: int, already: int, slots: int, enabled: bool, title: str) -> None:
        self.total, self.already = total, already
        self.count = 0
        self.t0 = time.perf_counter()
        self.slots: dict[int, tuple[str, float]] = {}
        self.n_slots = slots
        self.live = None
        self.title = title
        self.enabled = enabled
        if not enabled:
            return
        from rich.console import Console
        console = Console(stderr=True)
        if not console.is_terminal:
            return
        from rich.live import Live
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
        self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("runs  {task.fields[rate]}  elapsed {task.fields[elapsed]}  "
                                            "left {task.fields[left]}"), console=console)
        self.task = self.progress.add_task(title, total=total, completed=already, rate="-", elapsed="0:00:00",
                                           left="?")
        self.live = Live(get_renderable=self._render, console=console, refresh_per_second=2, transient=False)

    def _numbers(self) -> tuple[str, str, str]:
        el = time.perf_counter() - self.t0
        rate = self.count / el * 3600 if self.count and el > 0 else math.nan
        left = (self.total - self.already - self.count) / rate * 3600 if rate == rate and rate > 0 else math.nan
        if rate != rate:
            text = "- runs/h"
        else:
            text = f"{rate:,.0f} runs/h" if rate >= 10 else f"{rate:.2g} runs/h"
        return text, _hms(el), _hms(left)

    def _render(self):
        from rich.console import Group
        from rich.table import Table
        rate, el, left = self._numbers()
        self.progress.update(self.task, completed=self.already + self.count, rate=rate, elapsed=el, left=left)
        t = Table.grid(padding=(0, 2))
        now = time.perf_counter()
        for k in range(self.n_slots):
            what, since = self.slots.get(k, ("idle", now))
            t.add_row(f"  worker {k + 1}", what, _hms(now - since) if what != "idle" else "")
        return Group(self.progress, t)

    def __enter__(self):
        if self.live is not None:
            self.live.start()
        return self

    def __exit__(self, *exc):
        if self.live is not None:
            self.live.refresh()
            self.live.stop()

    def started(self, slot: int, chunk: Sequence[RunSpec]) -> None:
        label = chunk[0].name[:-3] + (f" +{len(chunk) - 1} more" if len(chunk) > 1 else "")
        self.slots[slot] = (label, time.perf_counter())

    def finished(self, slot: int, n_done: int) -> None:
        self.slots.pop(slot, None)
        self.count += n_done
        if self.live is None and self.enabled and n_done:
            rate, el, left = self._numbers()
            log.info("%s: %d/%d runs (%s, elapsed %s, left %s)", self.title, self.already + self.count,
                     self.total, rate, el, left)


# ------------------------------------------------------------------- driver
def _reason(exc: BaseException) -> str:
    if isinstance(exc, TaichiShrinkError):
        return str(exc)
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    text = lines[0] if len(lines) == 1 else f"{lines[0]} ... {lines[-1]}"
    return f"{type(exc).__name__}: {text}"


def run_sweep(spec: SweepSpec, directory: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, scheduler_timeout: float = 10.0,
              batch: int = DEFAULT_BATCH, checkpoint_every: float | None = None,
              progress: bool = True) -> SweepSummary:
    """Run (or resume) ``spec`` into ``directory``; see the module docstring.

    Parameters
    ----------
    workers : local worker processes (default: the usable CPU cores, at most one per chunk).
    scheduler : address of a Dask scheduler (``tcp://host:8786``) instead of local workers.
    scheduler_timeout : seconds to wait for the scheduler before giving up (the connection as a
        whole, handshake included, may take CONNECT_MARGIN s more).
    batch : most runs simulated together in one worker.
    checkpoint_every : strain interval of chunk checkpoints (None: no checkpoints), below
        every run's ``until``.
    progress : show the progress display (on a terminal; log lines otherwise).

    Raises :class:`ParameterError` / :class:`OutputPathError` for a bad option, a folder
    that holds another sweep, or an unreachable scheduler — before writing anything.
    """
    if not isinstance(spec, SweepSpec):
        raise ParameterError(f"parameter 'spec' = {spec!r:.200} must be a taichi_shrink.sweep.SweepSpec "
                             f"(SweepSpec.make(base_params, axes, samples, base_seed))")
    check_path(directory, "directory", "the sweep's folder")
    if isinstance(directory, str) and not directory.strip():
        raise ParameterError(f"option '--out' = {directory!r} is empty; give the sweep's folder, --out DIR")
    directory = Path(directory)
    if workers is not None and scheduler is not None:
        raise ParameterError("options '--workers' and '--scheduler' exclude each other: local worker "
                             "processes or a Dask cluster")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)):
        raise ParameterError(f"option '--workers' = {workers!r} must be an integer (>= 1)")
    if workers is not None and workers < 1:
        raise ParameterError(f"option '--workers' = {workers!r} is out of range; allowed: an integer >= 1")
    if isinstance(batch, bool) or not isinstance(batch, int):
        raise ParameterError(f"option '--batch' = {batch!r} must be an integer (>= 1)")
    if batch < 1:
        raise ParameterError(f"option '--batch' = {batch!r} is out of range; allowed: an integer >= 1")
    if checkpoint_every is not None:
        if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, (int, float)):
            raise ParameterError(f"option '--checkpoint-every' = {checkpoint_every!r} must be a number")
        untils = {r.params.until for r in spec.runs()}
        until = min(untils)
        if not (math.isfinite(checkpoint_every) and 0 < checkpoint_every < until):
            which = " (the smallest until of the sweep)" if len(untils) > 1 else ""
            raise ParameterError(f"option '--checkpoint-every' = {checkpoint_every!r} is out of range; allowed: a "
                                 f"strain interval, 0 < checkpoint_every < until = {until:g}{which}")
    if not (0 < scheduler_timeout < math.inf):
        raise ParameterError(f"option '--scheduler-timeout' = {scheduler_timeout!r} is out of range; allowed: > 0 s "
                             f"(finite)")
    if scheduler is None:
        check_local_inputs(spec, batch, workers)
    t_start = time.perf_counter()
    manifest = check_directory(spec, directory)
    backend = connect_scheduler(scheduler, scheduler_timeout) if scheduler is not None else None
    try:
        return _run(spec, directory, manifest, backend, workers, batch, checkpoint_every, progress, t_start)
    finally:
        if backend is not None:
            backend.close()


def effective_batch(batch: int, n_runs: int, n_slots: int) -> int:
    """Runs per batch: at most ``batch``, and few enough that every one of the ``n_slots``
    workers gets a batch."""
    return max(1, min(batch, math.ceil(n_runs / n_slots)))


def check_local_inputs(spec: SweepSpec, batch: int, workers: int | None) -> None:
    """What this machine's worker processes need, checked before anything is written: every
    seeds file readable and fitting its L, and the batches of the worker processes running
    at once within this machine's memory (not checked for a Dask cluster, whose workers have
    their own files and memory)."""
    from ..lattice import check_memory, load_seeds, memory_needed, physical_memory
    runs = spec.runs()
    for seeds, L in sorted({(str(r.params.seeds), r.params.L) for r in runs if r.params.seeds is not None}):
        load_seeds(seeds, L)
    n_slots = workers or default_workers()
    eff_batch = effective_batch(batch, len(runs), n_slots)
    total = physical_memory()
    for L in sorted({r.params.L for r in runs}):
        check_memory(L)                                   # one run alone
        at_once = min(n_slots * eff_batch, sum(r.params.L == L for r in runs))
        need = memory_needed(L, at_once) + (n_slots - 1) * memory_needed(L, 0)
        if total is not None and need > total:
            raise ParameterError(
                f"options '--workers' = {n_slots} and '--batch' = {batch}: {at_once} runs of L = {L} at once "
                f"({n_slots} worker processes, batches of up to {eff_batch}) need about {need / 2**30:,.0f} GiB, "
                f"and the machine has {total / 2**30:.0f} GiB; give fewer workers or a smaller batch")


def batch_dependent(params: Params) -> bool:
    """Whether a run's result depends on the other runs of its batch: with protocol
    ``rate`` and ``elastic_speedup > 1`` the fast-forwarded elastic stage ends for the
    whole batch at once (at the first break or criterion level of any of its samples)."""
    return params.protocol == "rate" and getattr(params, "elastic_speedup", 1.0) > 1.0


def _chunks_for(runs: list[RunSpec], manifest: dict[str, Any] | None, eff_batch: int) -> list[list[RunSpec]]:
    """The batches of this sweep: those the manifest recorded when a run's result depends
    on its batch (so a resumed sweep writes what the uninterrupted one would), else new
    ones of ``eff_batch``."""
    fresh = make_chunks(runs, eff_batch)
    saved = (manifest or {}).get("batches")
    if not saved:
        return fresh
    by_name = {r.name: r for r in runs}
    if sorted(n for b in saved for n in b) != sorted(by_name):
        log.warning("the batches recorded in the manifest do not match its runs; making new ones")
        return fresh
    old = [[by_name[n] for n in b] for b in saved]
    if not any(batch_dependent(c[0].params) and len(c) > 1 for c in old):
        return fresh
    if [[r.name for r in c] for c in fresh] != saved:
        log.info("keeping the batches of the first invocation (up to %d runs): a run's result depends on its "
                 "batch here (elastic_speedup > 1)", max(len(c) for c in old))
    return old


def _run(spec, directory, manifest, backend, workers, batch, checkpoint_every, progress, t_start) -> SweepSummary:
    runs = spec.runs()
    n_slots = backend.slots if backend is not None else (workers or default_workers())
    eff_batch = effective_batch(batch, len(runs), n_slots)
    chunks = _chunks_for(runs, manifest, eff_batch)
    dependent = any(batch_dependent(c[0].params) and len(c) > 1 for c in chunks)
    if manifest is None or manifest.get("batches") != [[r.name for r in c] for c in chunks]:
        write_manifest(spec, directory, [[r.name for r in c] for c in chunks], dependent)
    summary = SweepSummary(directory=directory, total=len(runs))
    claims = Claims(directory)
    claims.clear_stale()
    pending: set[str] = set()
    for r in runs:
        ok, why = run_is_complete(directory / r.name, r.params)
        if ok:
            summary.skipped.append(r.name)
        else:
            if (directory / r.name).exists():
                log.warning("%s will be redone: %s", r.name, why)
            pending.add(r.name)
    if not pending:
        summary.wall_time = time.perf_counter() - t_start
        log.info("sweep %s: nothing to do, all %d runs are complete", directory, len(runs))
        claims.cleanup()
        return summary
    # a job: the runs to simulate together, and those of them to write
    queue: deque[tuple[list[RunSpec], list[RunSpec]]] = deque()
    extra = 0
    for c in chunks:
        todo = [r for r in c if r.name in pending]
        if not todo:
            continue
        if len(todo) < len(c) and batch_dependent(c[0].params):
            queue.append((c, todo))          # the whole batch again, so the missing runs come out the same
            extra += len(c) - len(todo)
        else:
            queue.append((todo, todo))
    if extra:
        log.info("%d complete run%s simulated again (not written) with the missing runs of %s batch%s, so that "
                 "those come out as in the uninterrupted sweep (elastic_speedup > 1)", extra,
                 "s are" if extra > 1 else " is", "their" if extra > 1 else "its", "es" if extra > 1 else "")
    if backend is None:
        p0 = runs[0].params
        backend = _LocalBackend(min(n_slots, len(queue)), p0.arch, p0.threads, p0.precision)
        own_backend = True
    else:
        own_backend = False
    log.info("sweep %s: %d runs, %d complete, %d to do in batches of up to %d on %s", directory, len(runs),
             len(summary.skipped), len(pending), max(len(c) for c in chunks), backend.describe())
    inflight: dict[Any, tuple[int, list[RunSpec], list[RunSpec]]] = {}
    free = list(range(backend.slots))
    aborted = True
    display = _Display(len(runs), len(summary.skipped), backend.slots, progress, f"sweep {directory.name}")
    try:
        with display:
            while queue or inflight:
                while queue and free:
                    sim, write = queue.popleft()
                    write = _claim(write, claims, directory, summary)
                    if not write:
                        continue
                    if len(sim) != len(write) and not (batch_dependent(sim[0].params) and len(sim) > 1):
                        sim = write
                    ckpt = _checkpoint_path(directory, sim) if checkpoint_every is not None else None
                    slot = free.pop(0)
                    fut = backend.submit([r.params for r in sim], None if ckpt is None else str(ckpt),
                                         checkpoint_every)
                    inflight[fut] = (slot, sim, write)
                    display.started(slot, write)
                if not inflight:
                    break
                for fut in backend.wait(list(inflight), timeout=0.5):
                    slot, sim, write = inflight.pop(fut)
                    free.append(slot)
                    try:
                        res = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a worker's failure is reported, not raised
                        if len(sim) > 1:
                            log.warning("a batch of %d runs (%s ...) failed (%s); retrying its runs one by one%s",
                                        len(sim), sim[0].name, _reason(exc),
                                        " (each alone: with elastic_speedup > 1 not what the batch would "
                                        "give)" if batch_dependent(sim[0].params) else "")
                            queue.extendleft(([r], [r]) for r in reversed(write))
                        else:
                            summary.failed[sim[0].name] = _reason(exc)
                            log.error("run %s failed: %s", sim[0].name, _reason(exc))
                            claims.release(sim[0].name)
                        display.finished(slot, 0)
                        continue
                    _store(res, sim, write, directory, claims, summary)
                    display.finished(slot, len(write))
        aborted = False
    finally:
        if aborted:
            for fut in inflight:
                with contextlib.suppress(Exception):
                    fut.cancel()
        if own_backend:
            backend.close(abort=aborted)
        claims.release_all()
        claims.cleanup()
        summary.wall_time = time.perf_counter() - t_start
        if aborted:
            log.warning("sweep %s interrupted: %d runs done now; the runs in flight are lost, repeat the "
                        "command to resume", directory, len(summary.done))
    if not summary.failed and not summary.busy:
        _remove_empty(directory / CHECKPOINTS)
    for line in summary.lines():
        (log.info if line.startswith(("sweep", "cost")) else log.warning)(line)
    return summary


def _claim(chunk: list[RunSpec], claims: Claims, directory: Path, summary: SweepSummary) -> list[RunSpec]:
    """Claim the runs of a chunk; keep those this process holds and that are still to do."""
    out = []
    for r in chunk:
        who = claims.acquire(r.name)
        if who is not None:
            summary.busy[r.name] = who
            log.warning("%s is %s; leaving it", r.name, who)
            continue
        ok, _ = run_is_complete(directory / r.name, r.params)   # finished by another sweep meanwhile
        if ok:
            summary.skipped.append(r.name)
            claims.release(r.name)
            continue
        for tmp in directory.glob(f"{r.name}.*.tmp"):          # debris of a killed write
            tmp.unlink(missing_ok=True)
        out.append(r)
    return out


def _store(res: dict[str, Any], chunk: list[RunSpec], write: list[RunSpec], directory: Path, claims: Claims,
           summary: SweepSummary) -> None:
    from ..runfile import write_run
    summary.cpu_time += float(res["cpu"]) * len(write) / len(chunk)
    summary.resumed += bool(res.get("resumed"))
    names = {r.name for r in write}
    for r, data in zip(chunk, res["data"]):
        if r.name not in names:
            continue
        write_run(directory / r.name, data)
        claims.release(r.name)
        summary.done.append(r.name)
        log.debug("%s written (%s, %.1f s for %d runs)", r.name, res["worker"], res["wall"], len(chunk))
    if res.get("resumed"):
        log.info("%s ...: continued from its checkpoint", chunk[0].name)


def _remove_empty(d: Path) -> None:
    with contextlib.suppress(OSError):
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()
