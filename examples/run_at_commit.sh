#!/usr/bin/env bash
# Run (or continue) one experiment file from a snapshot checkout of one commit, so that every
# condition runs on the same code whatever happens to main meanwhile.
#   bash examples/run_at_commit.sh COMMIT EXPERIMENT_FILE OUT_DIR
# EXPERIMENT_FILE is a path inside the repository (read from the snapshot, as COMMIT has it);
# OUT_DIR is relative to this checkout. The snapshot is a git worktree of COMMIT with its own
# virtual environment (installed as the README says), under ../snapshots/<commit>/ (or
# $ASA_SNAPSHOTS). The log is appended to OUT_DIR.log. Finished runs are skipped and broken ones
# resumed, so the same command continues an experiment in a later session. In the background:
#   nohup bash examples/run_at_commit.sh COMMIT FILE OUT > /dev/null 2>&1 &
set -euo pipefail
commit=$(git rev-parse --verify "${1:?usage: run_at_commit.sh COMMIT EXPERIMENT_FILE OUT_DIR}^{commit}")
experiment=${2:?usage: run_at_commit.sh COMMIT EXPERIMENT_FILE OUT_DIR}
main=$(git rev-parse --show-toplevel)
out=$(realpath -m "${3:?usage: run_at_commit.sh COMMIT EXPERIMENT_FILE OUT_DIR}")
snapshots=${ASA_SNAPSHOTS:-$(dirname "$main")/snapshots}
snap="$snapshots/${commit:0:12}"
if [ ! -d "$snap/src" ]; then
  mkdir -p "$snap"
  git -C "$main" worktree add --detach "$snap/src" "$commit"
fi
if [ ! -x "$snap/venv/bin/asa" ]; then
  python -m venv "$snap/venv"
  (cd "$snap/src" && "$snap/venv/bin/pip" install --quiet -c constraints.txt torch==2.13.0 \
     -e ".[dev]")
fi
test "$(cd "$snap/src" && git rev-parse HEAD)" = "$commit"
mkdir -p "$(dirname "$out")"
echo "[run_at_commit] $(date -u +%FT%TZ) $experiment at $commit -> $out" >> "$out.log"
(cd "$snap/src" && MPLBACKEND=Agg ASA_SOURCE_COMMIT="$commit" "$snap/venv/bin/asa" experiment \
   "$experiment" --out "$out") >> "$out.log" 2>&1
