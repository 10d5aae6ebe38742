#!/usr/bin/env bash
# Run (or continue) the pre-registered reproduction grids from a snapshot checkout of one commit
# (examples/run_at_commit.sh), results into results/reproduction/<grid>/, logs beside them.
#   bash examples/run_reproduction.sh COMMIT [coin_gatherer|maze_bot ...]
# The same command continues a grid in a later session. In the background:
#   nohup bash examples/run_reproduction.sh COMMIT coin_gatherer maze_bot > /dev/null 2>&1 &
set -euo pipefail
commit=${1:?usage: run_reproduction.sh COMMIT [GRID ...]}
shift
main=$(git rev-parse --show-toplevel)
for grid in "${@:-coin_gatherer}"; do
  bash "$main/examples/run_at_commit.sh" "$commit" "examples/reproduction_$grid.yaml" \
    "$main/results/reproduction/$grid"
done
