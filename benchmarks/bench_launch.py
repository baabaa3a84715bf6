"""Cost of one Taichi kernel launch on the CPU backend: a parallel loop, a serialised
loop and an empty kernel (the reason the engine runs small systems serially).

    python benchmarks/bench_launch.py --threads 2
"""

import argparse
import time

import taichi as ti


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2000)
    args = ap.parse_args()
    ti.init(arch=ti.cpu, cpu_max_num_threads=args.threads, log_level=ti.WARN)
    x = ti.field(ti.f64, 1000)

    @ti.kernel
    def empty():
        pass

    @ti.kernel
    def parallel2():
        for i in range(2):
            x[i] += 0.1

    @ti.kernel
    def serial2():
        ti.loop_config(serialize=True)
        for i in range(2):
            x[i] += 0.1

    for name, k in (("empty kernel", empty), ("parallel loop, 2 elements", parallel2),
                    ("serial loop, 2 elements", serial2)):
        k()
        ti.sync()
        t0 = time.perf_counter()
        for _ in range(args.repeat):
            k()
        ti.sync()
        print(f"{name:28s} {(time.perf_counter() - t0) / args.repeat * 1e6:7.1f} us per launch "
              f"({args.threads} threads)")


if __name__ == "__main__":
    main()
