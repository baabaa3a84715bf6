#!/usr/bin/env bash
# The paper's protocol (render/paper.toml): L = 80, 200 samples, delta = 0, 0.05, ..., 1.
# Far too long for 2 cores (see the estimate in paper.toml): give it more workers
# (WORKERS=32 render/paper.sh) or a Dask cluster
# (WORKERS= render/paper.sh --scheduler tcp://host:8786). Resumable: run it again to continue.
exec "$(dirname "${BASH_SOURCE[0]}")/run_recipe.sh" paper "$@"
