"""Two sweeps of the same runs (same parameters and seeds but for one numerical setting,
such as the time step) compared run by run: does the setting change the results?

For every run file present in both folders (matched by name), the onset strain ε_k, the
critical strain ε_c (peak of M2/M1), the peak M2/M1 and the broken fraction n_b at a few
strains; then the paired differences B − A over all runs: mean, mean |·|, max |·|. Where a
value of δ has several runs, also the ensemble statistics of both sweeps (mean ± standard
error): ε_k, ε_c, the maximum of M_av(ε) = ⟨M2/M1⟩ and its strain, n_b.

    python benchmarks/compare_sweeps.py RUNS_A RUNS_B [--strains 0.02,0.03,0.04,0.05]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np

from taichi_shrink.analysis import Ensemble, RunObservables
from taichi_shrink.runfile import read_run


def observables(path: Path, strains: list[float]) -> dict[str, float]:
    run = read_run(path, snapshots=False)
    obs = RunObservables(strains=strains).compute(run)   # ε_k, ε_c, the maximum: exact, not on the grid
    out = {"eps_k": obs.onset_strain, "eps_c": obs.critical_strain, "max M2/M1": obs.max_M2_over_M1}
    out.update({f"n_b({e:g})": float(v) for e, v in zip(strains, obs.broken_fraction)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--strains", default="0.02,0.03,0.04,0.05")
    args = ap.parse_args()
    strains = [float(x) for x in args.strains.split(",")]
    names = sorted({p.name for p in args.a.glob("*.h5")} & {p.name for p in args.b.glob("*.h5")})
    if not names:
        raise SystemExit(f"no run file is in both {args.a} and {args.b}")
    rows = []
    for name in names:
        with h5py.File(args.a / name) as fa, h5py.File(args.b / name) as fb:
            pa, pb = json.loads(fa.attrs["params"]), json.loads(fb.attrs["params"])
        differ = sorted(k for k in pa if pa.get(k) != pb.get(k))
        rows.append((name, pa["delta"], differ, observables(args.a / name, strains),
                     observables(args.b / name, strains)))
    keys = list(rows[0][3])
    differ = sorted({k for r in rows for k in r[2]})
    print(f"{len(rows)} runs in both; parameters that differ: {', '.join(differ) or 'none'}\n")
    print("| run | delta | " + " | ".join(f"{k} A, B" for k in keys) + " |")
    print("|---" * (2 + len(keys)) + "|")
    for name, delta, _, a, b in rows:
        cells = [f"{a[k]:.4g}, {b[k]:.4g}" for k in keys]
        print(f"| {name} | {delta:g} | " + " | ".join(cells) + " |")
    print("\n| B − A over the runs | " + " | ".join(keys) + " |")
    print("|---" * (1 + len(keys)) + "|")
    d = {k: np.array([b[k] - a[k] for *_, a, b in rows]) for k in keys}
    for label, f in (("mean", np.mean), ("mean abs", lambda x: np.mean(np.abs(x))),
                     ("max abs", lambda x: np.max(np.abs(x)))):
        print(f"| {label} | " + " | ".join(f"{f(d[k]):.2g}" for k in keys) + " |")
    if len(rows) > len({r[1] for r in rows}):
        ensemble_table([args.a / n for n in names], [args.b / n for n in names], strains)


def ensemble_table(files_a: list[Path], files_b: list[Path], strains: list[float]) -> None:
    """Per δ with at least two runs: the ensemble statistics of A and B side by side."""
    ens = {k: Ensemble().compute(f) for k, f in (("A", files_a), ("B", files_b))}
    print("\n| delta | sweep | runs | eps_k | eps_c | max M_av (at strain) | "
          + " | ".join(f"n_b({e:g})" for e in strains) + " |")
    print("|---" * (6 + len(strains)) + "|")
    for ga, gb in zip(ens["A"].groups, ens["B"].groups):
        if ga.n_runs < 2:
            continue
        for name, g in (("A", ga), ("B", gb)):
            nb = [f"{np.interp(e, g.strains, g.n_b):.4f} ± {np.interp(e, g.strains, g.n_b_sem):.4f}"
                  for e in strains]
            print(f"| {g.delta:g} | {name} | {g.n_runs} | {g.eps_k_mean:.5f} ± {g.eps_k_sem:.5f} | "
                  f"{g.eps_c_mean:.5f} ± {g.eps_c_sem:.5f} | {g.M_av_max:.4g} ± {g.M_av_max_sem:.2g} "
                  f"({g.M_av_max_strain:.4f}) | " + " | ".join(nb) + " |")


if __name__ == "__main__":
    main()
