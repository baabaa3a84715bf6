#!/usr/bin/env bash
# The pictures shown in the README (MODEL.md §8: the paper's Fig. 1, 4 and 6).
# Run from the repository root:  bash render/gallery.sh     (about 5 minutes on 2 cores)
set -euo pipefail
OUT=${OUT:-render/gallery}
RUNS=${RUNS:-$(mktemp -d)}
L=${L:-40}
mkdir -p "$OUT/fig4"

# Fig. 1: (a, b) the polygons, boundary red, with the beam network; (c) the cracks
taichi-shrink run --L 12 --delta 0.3 --seed 1 --until 0.03 --out "$RUNS/fig1.h5" -q
taichi-shrink render "$RUNS/fig1.h5" --at 0 --mode lattice --out "$OUT/fig1ab_lattice.png"
taichi-shrink render "$RUNS/fig1.h5" --at 0.03 --mode cracks --out "$OUT/fig1c_cracks.png"

# Fig. 4: time evolution at delta = 0, beams coloured by eps_b / eps_th, and its movie
taichi-shrink run --L "$L" --delta 0 --seed 2 --until 0.04 \
    --snapshot-at 0.021,0.0225,0.024,0.027,0.032 --snapshot-dir "$OUT/fig4" \
    --movie "$OUT/fig4_delta0.mp4" --out "$RUNS/fig4.h5" -q

# Fig. 6: the fragments where the crack network connects (eps_c, the maximum of M2/M1)
for d in 0 0.3 0.65 0.8; do
    taichi-shrink run --L "$L" --delta "$d" --seed 3 --until 0.05 --out "$RUNS/fig6_$d.h5" -q
    taichi-shrink analyze "$RUNS/fig6_$d.h5" --grid 2 --out "$RUNS/fig6_$d.csv"
    eps_c=$(python -c "import csv, sys; print(next(csv.DictReader(open(sys.argv[1])))['eps_c'])" "$RUNS/fig6_$d.csv")
    taichi-shrink render "$RUNS/fig6_$d.h5" --at "$eps_c" --mode fragments --out "$OUT/fig6_delta$d.png"
    echo "delta = $d: eps_c = $eps_c"
done
# the fragments of the last one as a movie, made afterwards from its run file
taichi-shrink render "$RUNS/fig6_0.8.h5" --mode fragments --out "$OUT/fig6_delta0.8_fragments.mp4" -q
