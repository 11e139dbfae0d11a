#!/usr/bin/env bash
# Whether a network six times the shipped one's size holds the drawn sensors better: `paper`,
# the paper's network (64 -> 128 -> 128 -> 128 channels, 371 k parameters against light's 61
# k), trained as timesurface.sh's two-channel model `two` (the same 1,600 + 800 drawn-sensor
# shots, recipe, seed and epochs), and judged as it (`judge`: the nominal test set beside the
# independent emulator's shots, the drawn-sensor validation shots and the 20 sensor range
# ends). Needs experiments/generalise/timesurface.sh's `two` folder. About 65 min of training
# on 2 cores (light: 10).
#   [TSURF=runs/tsurf] bash experiments/generalise/capacity.sh OUT
set -euo pipefail
OUT=${1:?output folder}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
mkdir -p "$OUT"
train_two "$OUT/paper.pt" --variant paper
judge "$OUT/paper.pt" "$TSURF/two/test.npz" "$OUT/eval-paper.md" "$TSURF/two"
echo "paper: $OUT/eval-paper.md (against $TSURF/eval-two.md)"
