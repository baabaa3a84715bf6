"""Where the time of a time step goes: each named kernel of ``Engine.step`` timed on its
own, the team kernel's whole step on 1 and 2 threads, and the Python-side overhead of a
real run, all in one process on the same layer.

    python benchmarks/profile_step.py [--L 80] [--steps 300] [--out benchmarks/profile_L80.md]

The layer is loaded like ``taichi-shrink bench`` does: a sudden strain of 0.8 eps_th and
``--warmup`` steps, so that beams are breaking and cracks are open (contacts active).

- *kernels*: ``predict``, ``beam_forces``, ``contact_forces``, ``gather_forces``,
  ``integrate``, ``break_beams`` launched ``--steps`` times each with serial loops (one
  thread), minus the launch cost of an empty serial kernel measured the same way; the
  per-step cost of each is the time per launch, the fastest of ``ROUNDS`` such
  measurements (the first launches after the loading run can take several times as long
  as the later ones: an empty launch once measured 97 µs, then 12–15).
- *team kernel*: ``Engine.advance`` over ``--steps`` steps in one launch, with 1 and
  with 2 threads: the step as it runs (breaking checks merged into the beam pass; the
  wavefront kernel for layers that run it, ``Engine.wave_plan``). The one-thread rows
  are timed in a child process whose Taichi runtime has one thread, as a sweep worker's
  has (a team of one in a runtime of two threads stepped far slower: OPTIMISATION.md 77).
- *contacts off*: the team kernel on the same layer built with ``contacts=False``
  (the difference to the rows above is the contacts' share; the cracks differ slightly).
- ``--late STRAIN``: the layer is instead loaded by a real run to that strain, as late in
  a run as wanted (``--delta`` sets its disorder), and the steps timed continue that run.
- *run overhead*: ``Simulation.run`` of the same layer to ``--until`` against the time
  spent inside ``Engine.advance``: history records, checks, progress, Python.
- *contacts*: how many broken beams pass the bound that skips the exact overlap
  (``Engine.gap_reach``), and how many of those overlap and carry a contact force: what
  a tighter bound could still skip; and how many of them the polygons' pieces around
  the shared edge settle (``Engine.clip_pair``) without clipping the whole polygons.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


#: measurements of each kernel's time per launch; the fastest is kept
ROUNDS = 5


def _fastest(fn, repeats: int) -> float:
    """The fastest of ROUNDS measurements of ``fn``'s time per call [s]."""
    return min(_time(fn, repeats) for _ in range(ROUNDS))


def _time(fn, repeats: int) -> float:
    import taichi as ti
    fn()
    ti.sync()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    ti.sync()
    return (time.perf_counter() - t0) / repeats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--until", type=float, default=0.01, help="strain of the run-overhead run")
    ap.add_argument("--late", type=float, metavar="STRAIN",
                    help="load the layer by a real run (rate protocol) to this strain instead of "
                         "the sudden load: the contact-heavy late stage of a run")
    ap.add_argument("--delta", type=float, default=0.0, help="strength disorder of the layer")
    ap.add_argument("--out", help="also write the table (markdown) here")
    ap.add_argument("--one-thread", action="store_true", help=argparse.SUPPRESS)   # the child's part
    ap.add_argument("--state", help=argparse.SUPPRESS)      # the child's late layer (npz)
    ap.add_argument("--no-contacts", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    import taichi as ti

    import taichi_shrink
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    taichi_shrink.init(threads=1 if args.one_thread else 2)
    p = Params(L=args.L, seed=0, delta=args.delta)
    eps = 0.8 * p.eps_th
    per_step = p.strain_rate * p.dt

    # the evolving state of the late layer, copied into every simulation made below
    state_fields = ("q_corrected", "beam_intact", "beam_broken_at", "beam_broken_step", "sample_broken")
    late_state = None
    if args.state:
        with np.load(args.state) as d:
            late_state = {"n": int(d["n"]), "q": [d[f"q{k}"] for k in range(int(d["order"]))]}
            late_state.update({name: d[name] for name in state_fields})
            eps = float(d["eps"])
    elif args.late is not None:
        run = Simulation([Params(L=args.L, seed=0, delta=args.delta, until=args.late)])
        run.run()
        late_state = {"n": run.n, "q": [f.to_numpy() for f in run.engine.q]}
        late_state.update({name: getattr(run.engine, name).to_numpy() for name in state_fields})
        eps = run.strain
        del run

    def load(sim):
        """Bring a fresh simulation to the profiled state; returns its step count."""
        if late_state is None:
            sim.engine.advance(0, args.warmup, 0.0, eps)
            return args.warmup
        for f, a in zip(sim.engine.q, late_state["q"]):
            f.from_numpy(a)
        for name in state_fields:
            getattr(sim.engine, name).from_numpy(late_state[name])
        return late_state["n"]

    def advance(sim, n0: int, count: int) -> None:
        if late_state is None:
            sim.engine.advance(n0, count, 0.0, eps)       # held at the sudden strain
        else:
            sim.engine.advance(n0, count, per_step, 0.0)  # the run's loading goes on

    def loaded(serial: bool, team: int | None = None, params=None):
        sim = Simulation([params or p], serial=serial, team=team)
        sim.n_loaded = load(sim)
        return sim

    lines = []

    def out(s: str = "") -> None:
        print(s, flush=True)
        lines.append(s)

    def team_step(team: int, params=None) -> float:
        """Seconds per step of the team kernel, ``args.steps`` steps per launch."""
        s2 = loaded(serial=True, team=team, params=params)
        k = [s2.n_loaded]

        def chunk():
            advance(s2, k[0], args.steps)
            k[0] += args.steps
        return _time(chunk, 3) / args.steps

    p_free = Params(L=args.L, seed=0, delta=args.delta, contacts=False)
    if args.one_thread:
        print(json.dumps({"seconds_per_step": team_step(1, p_free if args.no_contacts else None)}))
        return 0

    def team_step_one_thread(contacts: bool) -> float:
        """team_step(1) in a child process whose Taichi runtime has one thread."""
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, os.path.abspath(__file__), "--L", str(args.L), "--steps", str(args.steps),
                   "--warmup", str(args.warmup), "--delta", repr(args.delta), "--one-thread"]
            if late_state is not None:                   # the child steps the same layer
                state = os.path.join(tmp, "state.npz")
                np.savez(state, n=late_state["n"], order=len(late_state["q"]), eps=eps,
                         **{f"q{k}": a for k, a in enumerate(late_state["q"])},
                         **{name: late_state[name] for name in state_fields})
                cmd += ["--late", repr(args.late), "--state", state]
            if not contacts:
                cmd.append("--no-contacts")
            done = subprocess.run(cmd, capture_output=True, text=True, check=True)
        return json.loads(done.stdout.strip().splitlines()[-1])["seconds_per_step"]

    sim = loaded(serial=True, team=1)
    e = sim.engine
    nb, npoly = sim.model.n_beams, sim.model.n_polygons
    broken = int(e.broken_counts().sum())
    how = (f"after a real run to strain {eps:.4g}" if late_state is not None else
           f"after the warm-up (sudden strain {eps:.4g})")
    out(f"L = {args.L}, delta = {args.delta:g}: {npoly} polygons, {nb} beams, {broken} broken {how}; "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    out()

    @ti.kernel
    def empty():
        ti.loop_config(serialize=True)
        for _ in range(1):
            pass

    launch = _fastest(empty, args.steps)
    n = sim.n_loaded
    kernels = [("predict", e.predict), ("beam_forces", lambda: e.beam_forces(eps)),
               ("contact_forces", e.contact_forces), ("gather_forces", e.gather_forces),
               ("integrate", e.integrate), ("break_beams", lambda: e.break_beams(eps, n))]
    # each kernel is launched many times on the same state: the ones that only read the
    # positions first, then those that move them (a repeated predict would extrapolate
    # the layer many steps ahead and open or close contacts that the step never sees)
    timing_order = ("beam_forces", "contact_forces", "gather_forces", "break_beams", "predict",
                    "integrate")
    fns = dict(kernels)
    measured = {name: max(0.0, _fastest(fns[name], args.steps) - launch) for name in timing_order}
    per = {name: measured[name] for name, _ in kernels}
    total = sum(per.values())
    out("| part of the step (one thread) | µs per step | share |")
    out("|---|---:|---:|")
    for name, t in per.items():
        out(f"| `{name}` | {t * 1e6:.1f} | {100 * t / total:.0f} % |")
    out(f"| sum of the six kernels | {total * 1e6:.1f} | 100 % |")
    out(f"| launch of one kernel (not included above) | {launch * 1e6:.1f} | |")
    out()

    out("| whole step | µs per step | M beam-steps/s |")
    out("|---|---:|---:|")
    out(f"| `Engine.step`: the six kernels, one launch each (serial loops) | "
        f"{(total + 6 * launch) * 1e6:.1f} | {nb / (total + 6 * launch) / 1e6:.1f} |")
    # the contacts' share of the team step: the same layer without contact forces
    for params, what in ((None, f"({args.steps} steps per launch)"), (p_free, "contacts off")):
        for team in (1, 2):
            t = team_step(team, params) if team > 1 else team_step_one_thread(params is None)
            kernel = "wavefront kernel" if sim.engine.wave else "team kernel"
            label = f"{kernel}, {team} thread{'s' if team > 1 else ''}"
            out(f"| {label}{',' if params is not None else ''} {what} | {t * 1e6:.1f} | {nb / t / 1e6:.1f} |")
    out()

    # Python-side overhead of a run: everything outside Engine.advance
    pr = Params(L=args.L, seed=0, until=args.until)
    run_sim = Simulation([pr], serial=True)
    inside = [0.0, 0]
    engine_advance = run_sim.engine.advance

    def timed_advance(*a, **kw):
        t0 = time.perf_counter()
        engine_advance(*a, **kw)
        ti.sync()
        inside[0] += time.perf_counter() - t0
        inside[1] += 1
    run_sim.engine.advance = timed_advance
    t0 = time.perf_counter()
    run_sim.run()
    wall = time.perf_counter() - t0
    steps = run_sim.n
    out(f"run to strain {args.until:g} ({steps} steps, team of {run_sim.engine.team}): {wall:.2f} s, of which "
        f"{inside[0]:.2f} s in {inside[1]} launches of the team kernel; outside it "
        f"{(wall - inside[0]) / steps * 1e6:.1f} µs per step ({100 * (wall - inside[0]) / wall:.1f} %)")
    # counted last, on a freshly loaded copy (the timings above moved the layer; a kernel
    # launched before them slowed the serial launches)
    fresh = loaded(serial=True, team=1).engine
    intact = fresh.beams_in_model_order(fresh.beam_intact.to_numpy()) != 0   # as contact_reach, beam_end_forces
    passing = (fresh.contact_reach() >= 0.0) & ~intact                   # pass Engine.may_touch
    candidates = int(passing.sum())
    settled = int(((fresh.contact_pieces() == 1) & passing).sum())
    fresh.compute_forces(eps)
    touching = int((np.any(fresh.beam_end_forces() != 0.0, axis=(1, 2)) & ~intact).sum())
    out(f"contacts: {candidates} of the {broken} broken beams pass the bound to the exact overlap "
        f"(Engine.gap_reach) in the profiled state, and {touching} of those overlap (a contact force); "
        f"the pieces around the shared edge settle {settled} of the {candidates} "
        f"(Engine.clip_pair), the others clip the whole polygons")
    from taichi_shrink.bench import describe_machine, machine_info
    out(f"on {describe_machine(machine_info())}")
    if args.out:
        from pathlib import Path
        Path(args.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
