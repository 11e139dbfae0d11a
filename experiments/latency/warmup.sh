#!/usr/bin/env bash
# Whether warming the model shortly before each BEHI shortens the live pipeline: the infer
# service of warmup.patch runs the last input once more, unpublished, infer.warm_lead_s (1 ms)
# before the next BEHI is due, on the even shots only, so one demo compares warmed and cold
# shots run side by side (the host's speed moves too much between two runs). Applied to a
# temporary worktree of HEAD; prints per mode the last event -> command p50 / p90 of each half.
#   [SHOTS=60] [MODES="hardware deadline"] bash experiments/latency/warmup.sh
set -euo pipefail
SHOTS=${SHOTS:-60}
MODES=${MODES:-hardware deadline}
ROOT=$(git rev-parse --show-toplevel)
TREE=$(mktemp -d)
trap 'git -C "$ROOT" worktree remove --force "$TREE"' EXIT
git -C "$ROOT" worktree add --detach --quiet "$TREE" HEAD
git -C "$TREE" apply "$ROOT/experiments/latency/warmup.patch"
cd "$TREE"  # the services start with -m from here: the worktree's code, not ROOT's
export PYTHONPATH=$TREE
served=$("$ROOT/.venv/bin/python" -c 'import services.infer.service as s; print(s.__file__)')
[[ $served == "$TREE"/* ]] || { echo "infer would run from $served, not $TREE" >&2; exit 1; }
for mode in $MODES; do
  "$ROOT/.venv/bin/evcatcher" demo --shots "$SHOTS" --seed 1 --mode "$mode" >"$TREE/demo.txt" 2>&1
  "$ROOT/.venv/bin/python" - "$mode" "$TREE/demo.txt" <<'PY'
import re, sys
import numpy as np
rows = [line.split() for line in open(sys.argv[2]) if re.match(r"^\s*\d+\s+\d+\.\d", line)]
latency = {int(r[0]): float(next(c for c in r if re.fullmatch(r"[\d.]+ms", c))[:-2]) for r in rows}
warm = [v for k, v in latency.items() if k % 2 == 0]
cold = [v for k, v in latency.items() if k % 2 == 1]
print(f"{sys.argv[1]}: warmed shots p50 {np.median(warm):.2f} / p90 {np.percentile(warm, 90):.2f} ms"
      f" ({len(warm)}), cold shots {np.median(cold):.2f} / {np.percentile(cold, 90):.2f} ms ({len(cold)})")
PY
done
