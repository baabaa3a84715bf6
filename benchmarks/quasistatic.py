"""Quasi-static convergence study (MODEL §5): does the result change when the strain
rate is halved?

For several seeds, runs the same layer at strain rates s, s/2, s/4 (protocol ``rate``)
and with the rate-independent ``relax`` protocol, and tabulates the onset strain and the
broken fraction n_b at a few strains as mean ± sample standard deviation over seeds.
Also reports, per rate, the largest per-seed difference to the relax reference.
With ``--dts`` each rate also runs at each of those time steps (the integration's
convergence: the same question for the time step instead of the rate).

    python benchmarks/quasistatic.py --L 40 --seeds 4 --rates 1,0.5,0.25 --delta 0 --out quasistatic.md
    python benchmarks/quasistatic.py --L 40 --seeds 4 --rates 0.5 --dts 2e-6,3e-6,4e-6 --out dt.md
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import taichi_shrink as ts


def n_b_at(result, strains):
    b = result.broken_at
    return np.array([(b <= e).sum() / b.size for e in strains])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--L", type=int, default=40)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--rates", default="1,0.5,0.25")
    ap.add_argument("--dts", default="", help="time steps [s], comma-separated (default: Params().dt)")
    ap.add_argument("--delta", type=float, default=0.0)
    ap.add_argument("--until", type=float, default=0.05)
    ap.add_argument("--strains", default="0.025,0.03,0.035,0.04,0.05")
    ap.add_argument("--no-relax", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="quasistatic.md")
    args = ap.parse_args()
    ts.init(threads=args.threads)
    rates = [float(x) for x in args.rates.split(",")]
    strains = [float(x) for x in args.strains.split(",")]
    default_dt = ts.Params().dt
    dts = [float(x) for x in args.dts.split(",")] if args.dts else [default_dt]
    protocols = [("rate", r, dt) for r in rates for dt in dts]
    protocols += [] if args.no_relax else [("relax", None, default_dt)]
    rows = {}
    for proto, rate, dt in protocols:
        onsets, nbs, walls = [], [], []
        for seed in range(args.seeds):
            kw = dict(L=args.L, delta=args.delta, seed=seed, until=args.until, protocol=proto, dt=dt)
            if rate is not None:
                kw["strain_rate"] = rate
            t0 = time.perf_counter()
            r = ts.simulate(ts.Params(**kw))
            walls.append(time.perf_counter() - t0)
            onsets.append(r.onset_strain)
            nbs.append(n_b_at(r, strains))
            print(f"{proto} s={rate} dt={dt:g} seed={seed}: onset {r.onset_strain:.5f}, "
                  f"n_b {np.round(nbs[-1], 4)}, {walls[-1]:.1f} s, {r.steps} steps", flush=True)
        rows[(proto, rate, dt)] = (np.array(onsets), np.array(nbs), np.array(walls))
    ref = rows.get(("relax", None, default_dt))
    dt_text = f"dt = {default_dt:g} s" if dts == [default_dt] else (
        "dt as in each row" + ("" if args.no_relax else f" (relax: {default_dt:g} s)"))
    lines = [f"Quasi-static study: L = {args.L}, delta = {args.delta:g}, {args.seeds} seeds, "
             f"{dt_text}, zeta = {ts.Params().zeta:g}; mean ± sd over seeds.", "",
             "| protocol | onset strain | " + " | ".join(f"n_b({e:g})" for e in strains)
             + " | max abs diff to relax (onset, n_b) | wall s/run |",
             "|---" * (len(strains) + 4) + "|"]
    for (proto, rate, dt), (on, nb, w) in rows.items():
        name = f"rate s = {rate:g} /s" if proto == "rate" else "relax"
        if proto == "rate" and dts != [default_dt]:
            name += f", dt = {dt:g} s"
        cells = [f"{on.mean():.5f} ± {on.std(ddof=1):.5f}"]
        cells += [f"{nb[:, k].mean():.4f} ± {nb[:, k].std(ddof=1):.4f}" for k in range(len(strains))]
        if ref is not None and proto == "rate":
            cells.append(f"{np.abs(on - ref[0]).max():.5f}, {np.abs(nb - ref[1]).max():.4f}")
        else:
            cells.append("—")
        cells.append(f"{w.mean():.1f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    Path(args.out).with_suffix(".json").write_text(json.dumps(
        {f"{p}:{r}:{dt:g}": {"onset": v[0].tolist(), "n_b": v[1].tolist(), "wall": v[2].tolist()}
         for (p, r, dt), v in rows.items()}, indent=1))
    print(text)


if __name__ == "__main__":
    main()
