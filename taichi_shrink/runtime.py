"""Start (and restart) the Taichi runtime. Nothing here runs at import time.

``init()`` must be called before any engine or rasterizer object is made; the command
line does it in ``main()``, the tests in a fixture. Calling it again with the same
settings does nothing; with other settings it resets Taichi (every existing field and
compiled kernel is dropped).
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import numbers
import os
from pathlib import Path

import taichi as ti

from .errors import ParameterError
from .params import MAX_THREADS

__all__ = ["init", "current", "real_dtype", "cores", "caches", "l2_bytes"]

log = logging.getLogger(__name__)
_STATE: dict | None = None

#: the most Taichi's offline cache of compiled kernels (``~/.cache/taichi``) may hold
#: [bytes]. Taichi's default, 100 MiB, is less than the kernels this package compiles for
#: its field shapes, precisions, team sizes and integrators (a run of the test suite
#: fills it), and past it Taichi deletes the least recently used quarter, which then
#: compile again: a first ``taichi-shrink run`` after such a cleaning spent 8.5 s of a
#: 10.2 s run in ``compile_kernel`` (cProfile, L = 80 to strain 0.005)
OFFLINE_CACHE_BYTES = 1 << 30


def cores() -> int:
    """CPU cores this process may run on [count]: its CPU affinity (``taskset``, or the
    cpuset a batch system or container gives it), which can be fewer than the machine's
    ``os.cpu_count()``; that count where the platform has no affinity."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _kib(size: str) -> int:
    """A cache size as sysfs writes it ("32K", "512K", "32768K", "2M", or bytes) [KiB]."""
    size = size.strip()
    if size[-1:] in ("K", "M", "G"):
        return int(size[:-1]) * {"K": 1, "M": 1024, "G": 1024 * 1024}[size[-1]]
    return int(size) // 1024


@functools.lru_cache(maxsize=1)
def caches() -> tuple[dict, ...]:
    """The caches of CPU 0, as Linux describes them (``/sys/devices/system/cpu/cpu0/cache``):
    each one's level, type (``Data``, ``Instruction``, ``Unified``), size [KiB], ways and
    the CPUs sharing it; empty where the platform does not say."""
    found = []
    for d in sorted(Path("/sys/devices/system/cpu/cpu0/cache").glob("index*")):
        try:
            entry = {name: (d / name).read_text().strip()
                     for name in ("level", "type", "size", "ways_of_associativity", "shared_cpu_list")}
            found.append({"level": int(entry["level"]), "type": entry["type"], "size_kib": _kib(entry["size"]),
                          "ways": int(entry["ways_of_associativity"]), "shared_cpus": entry["shared_cpu_list"]})
        except (OSError, ValueError, KeyError, IndexError):
            continue
    return tuple(found)


def l2_bytes() -> int | None:
    """Size of a core's L2 cache [bytes] (:func:`caches`), None where it is not known."""
    sizes = [c["size_kib"] for c in caches() if c["level"] == 2 and c["type"] != "Instruction"]
    return 1024 * sizes[0] if sizes else None


def init(arch: str = "cpu", threads: int = 0, precision: str = "f64", *,
         debug: bool = False, force: bool = False) -> dict:
    """Initialise Taichi.

    Parameters
    ----------
    arch : "cpu" or "cuda"
    threads : CPU threads (0: every core this process may run on, :func:`cores`), at most
        :data:`~taichi_shrink.params.MAX_THREADS` = max(256, 4 x those cores): Taichi
        starts them all here, and more than the machine can hold would hang the process.
        Results do not depend on it.
    precision : "f64" or "f32", the default float type of fields and kernels.
    """
    global _STATE
    if arch not in ("cpu", "cuda"):
        raise ParameterError(f"parameter 'arch' = {arch!r} is not allowed; choose one of cpu, cuda")
    if precision not in ("f64", "f32"):
        raise ParameterError(f"parameter 'precision' = {precision!r} is not allowed; choose one of f64, f32")
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral):
        raise ParameterError(f"parameter 'threads' = {threads!r} must be an integer (0: every core)")
    threads = int(threads)
    if not 0 <= threads <= MAX_THREADS:        # before Taichi starts a thread
        raise ParameterError(f"parameter 'threads' = {threads!r} is out of range; allowed: 0 <= threads <= "
                             f"{MAX_THREADS} ({MAX_THREADS} = max(256, 4 x the {cores()} cores this process "
                             f"may run on); 0 uses every core)")
    want = {"arch": arch, "threads": threads or cores(), "precision": precision, "debug": debug}
    if _STATE == want and not force:
        return _STATE
    if arch == "cpu" and threads > cores():
        log.warning("parameter 'threads' = %d is more than the %d cores this process may run on: the "
                    "threads of the step kernel spin while they wait for each other, so the run will be "
                    "much slower (the results are the same); 0 uses every core", threads, cores())
    if _STATE is not None:
        ti.reset()
    ti.set_logging_level(ti.WARN)   # no "Starting on arch" banner
    fp = ti.f64 if precision == "f64" else ti.f32
    kwargs = dict(default_fp=fp, default_ip=ti.i32, debug=debug, random_seed=0, fast_math=False,
                  log_level=ti.WARN, offline_cache=True, offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES)
    banner = io.StringIO()      # ti.init prints "[Taichi] Starting on arch=..." to stdout
    with contextlib.redirect_stdout(banner):
        if arch == "cpu":
            ti.init(arch=ti.cpu, cpu_max_num_threads=want["threads"], **kwargs)
        else:
            ti.init(arch=ti.cuda, **kwargs)
    log.debug(banner.getvalue().strip())
    if arch == "cuda" and ti.lang.impl.current_cfg().arch != ti.cuda:
        ti.reset()
        raise ParameterError("parameter 'arch' = 'cuda' is not available on this machine (no CUDA device)")
    _STATE = want
    log.debug("taichi initialised: %s", want)
    return _STATE


def current() -> dict | None:
    """The settings of the running Taichi runtime, or None before ``init``."""
    return _STATE


def real_dtype():
    """The Taichi float type chosen at ``init``."""
    if _STATE is None:
        raise RuntimeError("taichi_shrink.init() has not been called")
    return ti.f64 if _STATE["precision"] == "f64" else ti.f32
