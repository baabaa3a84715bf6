"""(A probe, not a feature: OPTIMISATION.md entries 44 and 101.) Two engines on the same
layer in one process, the second's fields moved to 2 MiB transparent huge pages, their
launches alternated; prints the median throughput of each, the median per-round ratio
(huge / 4 KiB pages) and in how many rounds the huge pages were faster.

    python benchmarks/probe_huge_pages.py [--L 320] [--threads 2] [--rounds 8]

Linux only. The fields of the second engine are found as the anonymous memory mappings
that its creation added (larger than 8 MiB; smaller layers get none, and nothing is
changed for them), then ``madvise(MADV_HUGEPAGE)`` and ``madvise(MADV_COLLAPSE)``
(Linux 6.1 or later) ask the kernel to back them with huge pages, whatever the machine's
``/sys/kernel/mm/transparent_hugepage/enabled`` says short of ``never``. It prints how
much of the process was in huge pages before and after (``AnonHugePages`` in
``/proc/self/smaps``). Both engines must end in the same state, bit for bit, which is
checked: the pages hold the same numbers.
"""

from __future__ import annotations

import argparse
import ctypes
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_schedules import bench_layer, same_state, time_alternated, twin_engine  # noqa: E402

MADV_HUGEPAGE = 14
MADV_COLLAPSE = 25
#: mappings smaller than this are left alone (the interpreter's and the allocator's own)
SMALLEST = 8 << 20
HUGE = 2 << 20


def anonymous_mappings() -> dict[int, int]:
    """start -> end of this process's anonymous writable mappings [bytes]."""
    out = {}
    with open("/proc/self/maps") as f:
        for line in f:
            cols = line.split()
            start, end = (int(x, 16) for x in cols[0].split("-"))
            if len(cols) < 6 and "w" in cols[1]:
                out[start] = end
    return out


def huge_kib() -> int:
    """This process's memory in transparent huge pages [KiB]."""
    with open("/proc/self/smaps") as f:
        return sum(int(line.split()[1]) for line in f if line.startswith("AnonHugePages:"))


def to_huge_pages(regions: list[tuple[int, int]]) -> list[tuple[int, int, int]]:
    """madvise each region's whole 2 MiB pages; returns (MiB, rc of HUGEPAGE, rc of COLLAPSE)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    done = []
    for start, end in regions:
        lo, hi = -(-start // HUGE) * HUGE, end // HUGE * HUGE
        if hi <= lo:
            continue
        done.append(((hi - lo) >> 20, libc.madvise(lo, hi - lo, MADV_HUGEPAGE),
                     libc.madvise(lo, hi - lo, MADV_COLLAPSE)))
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--L", type=int, default=320)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--beam-steps", type=float, default=4e6)
    args = ap.parse_args(argv)
    import taichi_shrink
    taichi_shrink.init(threads=args.threads)
    sim, eps = bench_layer(args.L, 1, args.threads)
    sim.engine.advance(0, 8, 0.0, eps)                 # the first engine's fields in place
    before = anonymous_mappings()
    other = twin_engine(sim, args.threads)
    other.advance(0, 8, 0.0, eps)
    after = anonymous_mappings()
    new = [(s, e) for s, e in after.items() if before.get(s) != e and e - s > SMALLEST]
    print(f"huge pages before: {huge_kib() / 1024:.0f} MiB")
    for mib, r1, r2 in to_huge_pages(new):
        print(f"madvise on {mib} MiB: MADV_HUGEPAGE {r1}, MADV_COLLAPSE {r2}")
    print(f"huge pages after: {huge_kib() / 1024:.0f} MiB")
    for e in (sim.engine, other):
        e.load(sim.model)
        e.advance(0, 500, 0.0, eps)
    t = time_alternated({"4k": sim.engine, "huge": other}, sim.model.n_beams, eps, args.rounds, args.beam_steps)
    r = np.array(t["huge"]) / np.array(t["4k"])
    print(f"L = {args.L}, {args.threads} threads: 4 KiB pages {np.median(t['4k']):.1f}, huge pages "
          f"{np.median(t['huge']):.1f} M beam-steps/s; ratio {np.median(r):.3f} (huge faster in {(r > 1).sum()} "
          f"of {r.size} rounds); same state: {same_state(sim.engine, other)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
