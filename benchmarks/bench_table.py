"""The README's performance table: ``taichi-shrink bench`` over sizes, batches, threads
and precisions, each configuration in its own process (Taichi starts once per process).

    python benchmarks/bench_table.py --out benchmarks/bench_table.md

Every row is measured with breaking active (strain 0.8 eps_th after a sudden load);
the L = 80 rows also time the numpy reference step in the same process (ratio column).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def bench(L, batch, threads, precision, steps, baseline=False, mode="auto", strain_ratio=0.8):
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        cmd = [sys.executable, "-m", "taichi_shrink.cli", "bench", "--L", str(L), "--batch", str(batch),
               "--threads", str(threads), "--precision", precision, "--steps", str(steps),
               "--warmup", str(max(100, steps // 4)), "--mode", mode, "--strain-ratio", str(strain_ratio),
               "--json", f.name] + (["--baseline"] if baseline else [])
        subprocess.run(cmd, check=True, capture_output=True)
        return json.loads(Path(f.name).read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="20,40,80,160,320")
    ap.add_argument("--batches", default="1,4,16")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--precisions", default="f64,f32")
    ap.add_argument("--max-polygons", type=int, default=110_000, help="skip larger batched systems")
    ap.add_argument("--out", default="bench_table.md")
    args = ap.parse_args()
    rows = []
    for L in map(int, args.sizes.split(",")):
        for batch in map(int, args.batches.split(",")):
            if batch * L * L > args.max_polygons or (batch > 1 and L > 40):
                continue
            for precision in args.precisions.split(","):
                for threads in map(int, args.threads.split(",")):
                    steps = max(50, int(4e7 / (batch * 3 * L * L)))
                    r = bench(L, batch, threads, precision, min(steps, 20000),
                              baseline=(L == 80 and batch == 1 and precision == "f64"))
                    rows.append(r)
                    if L == 80 and batch == 1 and precision == "f64":   # Engine.step's kernels too
                        rows.append(bench(L, batch, threads, precision, min(steps, 20000), mode="parallel"))
                    print(json.dumps({k: r[k] for k in ("L", "batch", "threads", "precision", "mode",
                                                        "steps_per_s", "beam_steps_per_s")}), flush=True)
    lines = ["| L | batch | threads | precision | kernel mode | steps/s | M beam-steps/s | bytes/polygon | numpy ratio |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = f"{r['ratio_vs_numpy']:.0f}x ({r['numpy_beam_steps_per_s'] / 1e6:.2f} M)" if "ratio_vs_numpy" in r else ""
        lines.append(f"| {r['L']} | {r['batch']} | {r['threads']} | {r['precision']} | {r['mode']} | "
                     f"{r['steps_per_s']:.0f} | {r['beam_steps_per_s'] / 1e6:.1f} | {r['bytes_per_polygon']:.0f} | {ratio} |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    Path(args.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
