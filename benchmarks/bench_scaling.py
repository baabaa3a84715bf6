"""Cost per step against layer size, measured side by side: ``taichi-shrink bench`` for
each L in turn, repeated in rounds (so that a slow spell of the shared machine hits every
size alike), with the median beam-steps/s per size and its ratio to the mean of the
medians.

    python benchmarks/bench_scaling.py [--sizes 20,40,80,160,320] [--rounds 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def bench(L: int, threads: int) -> float:
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        subprocess.run([sys.executable, "-m", "taichi_shrink.cli", "bench", "--L", str(L),
                        "--threads", str(threads), "--json", f.name], check=True, capture_output=True)
        return json.loads(Path(f.name).read_text())["beam_steps_per_s"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="20,40,80,160,320")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.sizes.split(",")]
    runs: dict[int, list[float]] = {L: [] for L in sizes}
    for r in range(args.rounds):
        for L in sizes:
            runs[L].append(bench(L, args.threads))
            print(f"round {r + 1}: L = {L}: {runs[L][-1] / 1e6:.1f} M beam-steps/s", flush=True)
    med = {L: statistics.median(v) for L, v in runs.items()}
    mean = statistics.fmean(med.values())
    print(f"\n| L | runs (M beam-steps/s) | median | median / mean of medians |")
    print("|---|---|---|---|")
    for L in sizes:
        print(f"| {L} | {', '.join(f'{x / 1e6:.1f}' for x in runs[L])} | {med[L] / 1e6:.1f} | {med[L] / mean:.2f} |")
    print(f"\nfastest / slowest median: {max(med.values()) / min(med.values()):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
