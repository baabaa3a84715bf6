"""``taichi-shrink bench``: time the full time step in steady state with breaking active.

The layer is put at a strain where beams are breaking (a sudden strain of 0.8 eps_th,
then ``--warmup`` steps), then ``--steps`` steps of the full step (predict, beam forces,
contacts, gather with substrate and damping, integrate, break) are timed. With
``--baseline`` the plain vectorized numpy implementation of the same step (the test
suite's reference, ``tests/reference.py``) is timed on the same layer and the ratio printed,
and a lean vectorized numpy rotational-bond step: the same step without contacts (whose
exact pairs the reference computes in a Python loop), ``reference.BondStep``, on one core.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import platform
import time
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import ParameterError
from .runfile import check_writable
from .runtime import caches, cores

log = logging.getLogger(__name__)


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--L", type=int, default=80, help="lattice size (default 80)")
    p.add_argument("--batch", type=int, default=1, help="samples run together as one system")
    p.add_argument("--threads", type=int, default=0, help="CPU threads (0: every core this process may run on)")
    p.add_argument("--steps", type=int, default=2000, help="timed steps")
    p.add_argument("--warmup", type=int, default=500, help="untimed steps first")
    p.add_argument("--precision", choices=("f64", "f32"), default="f64")
    p.add_argument("--arch", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--mode", choices=("auto", "serial", "parallel"), default="auto",
                   help="serial: the team kernel (a chunk of steps per launch, shared by the threads; "
                        "the wavefront kernel for layers whose fields take 16 times the team's L2 caches "
                        "or more); "
                        "parallel: one launch per kernel per step (Engine.step); auto: team on the CPU")
    p.add_argument("--strain-ratio", type=float, default=0.8,
                   help="imposed strain in units of eps_th (0.8: breaking active; 0.3: elastic, no breaks)")
    p.add_argument("--baseline", action="store_true", help="also time the numpy reference step, and a lean numpy bond step without contacts")
    p.add_argument("--json", metavar="FILE", help="write the result as JSON")


def _reference_module():
    for base in (Path.cwd(), Path(__file__).resolve().parent.parent):
        f = base / "tests" / "reference.py"
        if f.is_file():
            spec = importlib.util.spec_from_file_location("taichi_shrink_tests_reference", f)
            mod = importlib.util.module_from_spec(spec)
            import sys
            sys.modules[spec.name] = mod     # dataclasses look the module up
            spec.loader.exec_module(mod)
            return mod
    raise ParameterError("option '--baseline' needs the source tree's tests/reference.py; run bench from a checkout")


def run_bench(L: int = 80, batch: int = 1, threads: int = 0, steps: int = 2000, warmup: int = 500,
              precision: str = "f64", arch: str = "cpu", mode: str = "auto", baseline: bool = False,
              strain_ratio: float = 0.8) -> dict:
    """Time the full step; returns a dict with ``beam_steps_per_s``, ``steps_per_s`` etc."""
    import taichi as ti

    from .lattice import check_memory
    from .params import Params
    from .runtime import init
    from .engine.latency import round_trip_ns
    from .simulation import Simulation
    for name, v, lo in (("L", L, 3), ("batch", batch, 1), ("steps", steps, 1), ("warmup", warmup, 0),
                        ("threads", threads, 0)):
        if v < lo:
            raise ParameterError(f"option '--{name}' = {v} is out of range; allowed: {name} >= {lo}")
    if not 0 <= strain_ratio <= 2:
        raise ParameterError(f"option '--strain-ratio' = {strain_ratio} is out of range; allowed: 0 <= ratio <= 2")
    # L and batch against the machine's memory, as run and sweep check them, before the
    # batch's parameters and layers are made
    check_memory(L, batch)
    init(arch, threads, precision)
    params = [Params(L=L, seed=s, precision=precision, arch=arch) for s in range(batch)]
    sim = Simulation(params, serial=None if mode == "auto" else mode == "serial")
    eng = sim.engine
    eps = strain_ratio * params[0].eps_th
    eng.advance(0, warmup, 0.0, eps)
    ti.sync()
    t0, c0 = time.perf_counter(), time.process_time()
    eng.advance(warmup, steps, 0.0, eps)
    ti.sync()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    broken = int(eng.broken_counts().sum())
    nb = sim.model.n_beams
    out = {"L": L, "batch": batch, "strain": eps, "threads": threads or cores(), "precision": precision,
           "arch": arch, "mode": ("wavefront" if eng.wave else "team") if eng.serial else "step", "team": eng.team if eng.serial else 0,
           "polygons": sim.model.n_polygons,
           "beams": nb, "steps": steps, "wall_s": wall, "steps_per_s": steps / wall,
           "beam_steps_per_s": steps * nb / wall, "broken_beams": broken,
           "bytes_per_polygon": eng.field_bytes() / sim.model.n_polygons,
           # the process's CPU time over the wall time of the timed steps: the team's threads
           # spin while they wait, so below the team's size they lost their cores to other work
           "cores_used": cpu / wall,
           "machine": platform.machine(), **machine_info(),
           # two of the team's threads hearing from each other [ns] (engine/latency.py): a
           # small layer's rate on two threads moves with it
           "round_trip_ns": round_trip_ns() if eng.serial and eng.team > 1 else None}
    if baseline:
        ref = _reference_module()
        q = eng.get_q(0)
        intact = np.isnan(eng.broken()[0])
        n_ref = max(3, min(50, steps // 20))
        lat0 = sim.lattices[0]
        b0 = lat0.n_beams
        # the reference's full step, and a lean vectorized numpy rotational-bond step (the
        # same step without contacts, whose exact pairs the reference computes in a Python
        # loop), on one core
        for key, timed, n in (("numpy", ref.benchmark_step, n_ref),
                              ("numpy_bonds", ref.bonds_benchmark_step, 10 * n_ref)):
            sec = timed(lat0, params[0], q[:lat0.n_polygons], intact[:b0], eps, n)
            out[f"{key}_steps_per_s"] = 1.0 / sec
            out[f"{key}_beam_steps_per_s"] = b0 / sec
            out[f"ratio_vs_{key}"] = out["beam_steps_per_s"] / out[f"{key}_beam_steps_per_s"]
    return out


def machine_info() -> dict:
    """What a timing was measured on, as far as Linux tells: the CPU's model name
    (``/proc/cpuinfo``; else :func:`platform.processor`), the cores this process may run
    on, and each cache of core 0 (``/sys/devices/system/cpu/cpu0/cache``): level, type,
    size [KiB], ways and the CPUs sharing it. Machines of one name differ here from day
    to day, and a rate is comparable only with one measured on the same CPU."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Model", "cpu model"):
                model = value.strip()
                break
    except OSError:
        pass
    return {"cpu": model or platform.processor() or platform.machine(), "cores": cores(),
            "caches": [dict(c) for c in caches()]}


def describe_machine(info: dict) -> str:
    """One line of :func:`machine_info`: ``AMD EPYC, 2 cores; L1d 32 KiB, L2 512 KiB, L3 32 MiB``."""
    def size(kib: int) -> str:
        return f"{kib // 1024} MiB" if kib >= 1024 and kib % 1024 == 0 else f"{kib} KiB"
    parts = [f"L{c['level']}{'d' if c['type'] == 'Data' else ''} {size(c['size_kib'])}"
             for c in info["caches"] if c["type"] != "Instruction"]
    n = info["cores"]
    return f"{info['cpu']}, {n} core{'' if n == 1 else 's'}" + (f"; {', '.join(parts)}" if parts else "")


def cmd_bench(args: argparse.Namespace) -> int:
    if args.json is not None and not str(args.json):
        raise ParameterError("option '--json' = '' is empty: give the JSON file to write, --json FILE, or leave "
                             "it out")
    if args.json:
        check_writable(args.json, "JSON file")            # before the minutes of timing
    res = run_bench(args.L, args.batch, args.threads, args.steps, args.warmup, args.precision,
                    args.arch, args.mode, args.baseline, args.strain_ratio)
    line = (f"L={res['L']} batch={res['batch']} threads={res['threads']} {res['precision']} {res['mode']}: "
            f"{res['steps_per_s']:.0f} steps/s, {res['beam_steps_per_s'] / 1e6:.1f} M beam-steps/s "
            f"({res['beams']} beams, {res['broken_beams']} broken, {res['bytes_per_polygon']:.0f} B/polygon, "
            f"{res['cores_used']:.2f} cores used)")
    if "ratio_vs_numpy" in res:
        line += (f"; numpy reference {res['numpy_beam_steps_per_s'] / 1e6:.2f} M beam-steps/s, "
                 f"ratio {res['ratio_vs_numpy']:.1f}x; lean numpy bond step without contacts "
                 f"{res['numpy_bonds_beam_steps_per_s'] / 1e6:.2f} M, ratio {res['ratio_vs_numpy_bonds']:.1f}x")
    print(line)
    print(f"on {describe_machine(res)}" + (f"; threads' round trip {res['round_trip_ns']:.0f} ns"
                                            if res.get("round_trip_ns") else ""))
    if args.json:
        with atomic_write(args.json) as tmp:
            Path(tmp).write_text(json.dumps(res, indent=1))
    return 0
