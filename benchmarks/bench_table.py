"""The README's performance table: ``taichi-shrink bench`` over sizes, batches, threads
and precisions, each configuration in its own process (Taichi starts once per process).

    python benchmarks/bench_table.py --out benchmarks/bench_table.md [--rounds 3]

Every row is measured with breaking active (strain 0.8 eps_th after a sudden load and
``WARMUP`` untimed steps);
the L = 80 rows also time the numpy reference step in the same process (ratio column).

This host's speed drifts by tens of per cent within minutes, so one pass over the rows
can meet a slow spell on some of them. With ``--rounds N`` the whole list of rows is run
N times, forwards and backwards in turn, and each row gives the fastest, the median and the slowest of them (the numpy reference is timed in the
first round only); ``--from-json FILE`` writes the table again from the rows a run saved.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


#: untimed steps after the sudden load, the same for every row (``taichi-shrink bench``'s
#: default), so that no row is timed in the first burst of breaking that follows the load
#: (a quarter of the timed steps, as before, left the large layers, whose timed runs are
#: short, 100 steps at L = 320)
WARMUP = 500


def bench(L, batch, threads, precision, steps, baseline=False, mode="auto", strain_ratio=0.8):
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        cmd = [sys.executable, "-m", "taichi_shrink.cli", "bench", "--L", str(L), "--batch", str(batch),
               "--threads", str(threads), "--precision", precision, "--steps", str(steps),
               "--warmup", str(WARMUP), "--mode", mode, "--strain-ratio", str(strain_ratio),
               "--json", f.name] + (["--baseline"] if baseline else [])
        subprocess.run(cmd, check=True, capture_output=True)
        return json.loads(Path(f.name).read_text())


def configurations(args) -> list[dict]:
    """The table's rows, in order: (L, batch, threads, precision, steps, mode, baseline)."""
    rows = []
    for L in map(int, args.sizes.split(",")):
        for batch in map(int, args.batches.split(",")):
            if batch * L * L > args.max_polygons or (batch > 1 and L > 40):
                continue
            for precision in args.precisions.split(","):
                for threads in map(int, args.threads.split(",")):
                    steps = min(max(50, int(4e7 / (batch * 3 * L * L))), 20000)
                    ref = L == 80 and batch == 1 and precision == "f64"
                    rows.append(dict(L=L, batch=batch, threads=threads, precision=precision, steps=steps,
                                     mode="auto", baseline=ref))
                    if ref:                       # Engine.step's kernels too
                        rows.append(dict(L=L, batch=batch, threads=threads, precision=precision, steps=steps,
                                         mode="parallel", baseline=False))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="20,40,80,160,320")
    ap.add_argument("--batches", default="1,4,16")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--precisions", default="f64,f32")
    ap.add_argument("--max-polygons", type=int, default=110_000, help="skip larger batched systems")
    ap.add_argument("--rounds", type=int, default=1, help="passes over the rows (medians and ranges)")
    ap.add_argument("--out", default="bench_table.md")
    ap.add_argument("--from-json", metavar="FILE", help="write the table again from the rows a run saved")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error(f"--rounds {args.rounds}: allowed: an integer >= 1")
    if args.from_json:
        rows = json.loads(Path(args.from_json).read_text())
        write_table(rows, len(rows[0]["beam_steps_per_s_rounds"]), args.out)
        return
    configs = configurations(args)
    runs: list[list[dict]] = [[] for _ in configs]
    for r in range(args.rounds):
        order = range(len(configs)) if r % 2 == 0 else reversed(range(len(configs)))
        for k in order:
            c = configs[k]
            res = bench(c["L"], c["batch"], c["threads"], c["precision"], c["steps"],
                        baseline=c["baseline"] and r == 0, mode=c["mode"])
            runs[k].append(res)
            print(json.dumps({"round": r + 1, **{key: res[key] for key in
                                                 ("L", "batch", "threads", "precision", "mode",
                                                  "steps_per_s", "beam_steps_per_s")}}), flush=True)
    rows = [summary(per) for per in runs]
    write_table(rows, args.rounds, args.out)


def summary(per: list[dict]) -> dict:
    """One row from its runs in the rounds: the fields of the run nearest the median
    throughput, with the medians, and every round's throughput
    (``beam_steps_per_s_rounds``, ``steps_per_s_rounds``); the numpy reference from the
    round that timed it."""
    median = statistics.median(x["beam_steps_per_s"] for x in per)
    r = dict(min(per, key=lambda x: abs(x["beam_steps_per_s"] - median)))
    r["steps_per_s"] = statistics.median(x["steps_per_s"] for x in per)
    r["beam_steps_per_s"] = median
    r["beam_steps_per_s_rounds"] = [x["beam_steps_per_s"] for x in per]
    r["steps_per_s_rounds"] = [x["steps_per_s"] for x in per]
    r["round_trip_ns_rounds"] = [x.get("round_trip_ns") for x in per]
    for x in per:
        for key in ("ratio_vs_numpy", "numpy_beam_steps_per_s"):
            if key in x:
                r[key] = x[key]
    return r


def write_table(rows: list[dict], rounds: int, out: str) -> None:
    """The markdown table (and the rows as JSON beside it). With several rounds, the
    throughput of the fastest round, the median and the slowest: this host's drift only
    ever slows a run down, so the fastest round is the nearest to the code's own speed,
    and the spread shows how much the machine moved."""
    several = rounds > 1
    head = ("| L | batch | threads | precision | kernel mode | steps/s | M beam-steps/s "
            + ("(fastest of the rounds) | median | slowest " if several else "")
            + "| bytes/polygon | numpy ratio |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    if rows and "cpu" in rows[0]:                 # rows saved before the machine was recorded lack it
        from taichi_shrink.bench import describe_machine
        lines = [f"Measured on {describe_machine(rows[0])}.", ""] + lines
    trips = sorted(t for r in rows for t in r.get("round_trip_ns_rounds", []) if t)
    if trips:                                     # taichi-shrink bench's, where a team of two stepped
        lines = lines[:-2] + [f"Two threads' round trip (engine/latency.py) after the runs of a team of "
                              f"two or more: {trips[0]:.0f}–{trips[-1]:.0f} ns, median "
                              f"{statistics.median(trips):.0f} ns ({len(trips)} runs).", ""] + lines[-2:]
    for r in rows:
        rates = sorted(r["beam_steps_per_s_rounds"])
        ratio = f"{r['ratio_vs_numpy']:.0f}x ({r['numpy_beam_steps_per_s'] / 1e6:.2f} M)" if "ratio_vs_numpy" in r else ""
        rate = (f"{max(r['steps_per_s_rounds']):.0f} | {rates[-1] / 1e6:.1f} | {statistics.median(rates) / 1e6:.1f} | "
                f"{rates[0] / 1e6:.1f}") if several else f"{r['steps_per_s']:.0f} | {r['beam_steps_per_s'] / 1e6:.1f}"
        lines.append(f"| {r['L']} | {r['batch']} | {r['threads']} | {r['precision']} | {r['mode']} | "
                     f"{rate} | {r['bytes_per_polygon']:.0f} | {ratio} |")
    Path(out).write_text("\n".join(lines) + "\n")
    Path(out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
