#!/usr/bin/env bash
# Run one sweep recipe of render/ and draw its report.
#
#   render/run_recipe.sh NAME [extra taichi-shrink sweep options ...]
#
# NAME is a recipe: render/NAME.toml holds the sweep (parameters, [sweep] samples,
# base_seed, batch). The run files go to $RUNS (default runs/NAME, beside render/; they
# are large, keep them out of git), the figures and the table to $OUT (default
# render/NAME/). $WORKERS worker processes (default 2). The sweep is resumable: run the
# same command again after an interruption (Ctrl-C, kill -9, a reboot) and it continues
# where it stopped; batches checkpoint every $CHECKPOINT of strain (default 0.005).
# Extra options go to the sweep, e.g. --scheduler tcp://host:8786 instead of local workers
# (then leave WORKERS empty: WORKERS= render/run_recipe.sh paper --scheduler ...).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
name="${1:?usage: render/run_recipe.sh NAME [sweep options]  (NAME: reduced or paper)}"
shift
recipe="$here/$name.toml"
[[ -f "$recipe" ]] || { echo "no recipe $recipe" >&2; exit 2; }
RUNS="${RUNS:-$root/runs/$name}"
OUT="${OUT:-$here/$name}"
WORKERS="${WORKERS-2}"
CHECKPOINT="${CHECKPOINT:-0.005}"
workers=()
[[ -n "$WORKERS" ]] && workers=(--workers "$WORKERS")
start=$(date +%s)
taichi-shrink sweep --config "$recipe" "${workers[@]}" --checkpoint-every "$CHECKPOINT" --out "$RUNS" "$@"
taichi-shrink report "$RUNS" --out "$OUT"
echo "recipe $name: run files in $RUNS, figures and table in $OUT ($(( $(date +%s) - start )) s)"
