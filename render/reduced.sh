#!/usr/bin/env bash
# The reduced reproduction (render/reduced.toml): L = 40, 40 samples, 11 values of delta,
# on 2 local worker processes. Resumable: run it again to continue.
exec "$(dirname "${BASH_SOURCE[0]}")/run_recipe.sh" reduced "$@"
