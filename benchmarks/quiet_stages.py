"""Is there an idle stage after the first break? For each chunk of a default L = 80 run
to strain 0.05 (rate protocol), the largest breaking criterion of an intact beam and the
number of beams broken in it; prints the share of the steps after the onset that lie in
chunks with no break and every criterion below a threshold (the chunks a fast-forward
"between breaking events" could skip).

    python benchmarks/quiet_stages.py [--delta 0] [--L 80]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delta", type=float, default=0.0)
    ap.add_argument("--L", type=int, default=80)
    ap.add_argument("--until", type=float, default=0.05)
    args = ap.parse_args(argv)

    import taichi_shrink
    from taichi_shrink.params import Params
    from taichi_shrink.simulation import Simulation

    taichi_shrink.init("cpu", 0, "f64")
    sim = Simulation(Params(L=args.L, until=args.until, delta=args.delta))
    e = sim.engine
    rows = []
    advance = e.advance

    def recorded(n0, count, inc, base):
        before = int(e.broken_counts().sum())
        e.exact_criterion = True                 # the largest criterion, not a bound of it
        advance(n0, count, inc, base)
        rows.append((base + (n0 + count) * inc, count, e.take_max_criterion(),
                     int(e.broken_counts().sum()) - before))
    e.advance = recorded
    sim.run()
    r = np.array(rows)
    onset = r[np.flatnonzero(r[:, 3] > 0)[0], 0]
    post = r[r[:, 0] > onset]
    total = post[:, 1].sum()
    print(f"L = {args.L}, delta = {args.delta:g}: onset in the chunk ending at strain {onset:.4f}; "
          f"{total:.0f} steps after it in {len(post)} chunks")
    for thr in (0.5, 0.8, 0.9, 0.99):
        quiet = (post[:, 3] == 0) & (post[:, 2] < thr)
        print(f"  no break and every criterion < {thr:g}: {post[quiet, 1].sum():.0f} steps "
              f"({100 * post[quiet, 1].sum() / total:.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
