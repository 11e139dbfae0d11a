#!/usr/bin/env bash
# Whether drawing the training sensors from ranges wider than the documented ones holds the TTC
# at the documented ends: `wider`, trained from scratch as experiments/generalise/
# timesurface.sh trains its `two` arm (same shots, seeds, recipe and judged sets), but with
# WIDER's ranges in place of [sensor_ranges]' own for the training shots. Judged by `evcatcher
# eval --compare` on SETS (timesurface.sh's `two` folder: the nominal test set, the emulator's
# shots, the drawn-sensor validation shots and the 20 range ends, all as two-channel BEHIs);
# compare with TSURF/eval-two.md. About 5 min of simulation and 10 min of training on 2 cores.
#   [TSURF=runs/tsurf] [SHOTS=1600] [EPOCHS=5] [WIDER="--set ..."] bash experiments/generalise/wider.sh OUT
set -euo pipefail
OUT=${1:?output folder}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
SETS=${SETS:-$TSURF/two}
SHOTS=${SHOTS:-1600}
EPOCHS=${EPOCHS:-5}
FAST_SHOTS=$((SHOTS / 2))
WIDER=${WIDER:---set sensor_ranges.wall_mean=[0.05,0.7] --set sensor_ranges.threshold_on=[0.05,0.7] --set sensor_ranges.threshold_off=[0.05,0.7]}
mkdir -p "$OUT"
# shellcheck disable=SC2086
[ -f "$OUT/train.npz" ] || {
  $EVC dataset generate "$OUT/train" --shots "$SHOTS" --seed 1000 --force --jobs 2 $SIDESPIN \
    $NOCAM $WIDER >/dev/null
  $EVC dataset samples "$OUT/train" "$OUT/train.npz" >/dev/null
}
# shellcheck disable=SC2086
[ -f "$OUT/train-fast.npz" ] || {
  $EVC dataset generate "$OUT/train-fast" --shots "$FAST_SHOTS" --seed 1500 --force --jobs 2 \
    $SIDESPIN $FAST $NOCAM $WIDER >/dev/null
  $EVC dataset samples "$OUT/train-fast" "$OUT/train-fast.npz" >/dev/null
}
# shellcheck disable=SC2086
[ -f "$OUT/wider.pt" ] || $EVC train --samples "$OUT/train.npz" --samples "$OUT/train-fast.npz" \
  --val "$SETS/val.npz" --out "$OUT/wider.pt" --epochs "$EPOCHS" $SCRATCH | tee "$OUT/wider.log"
judge "$OUT/wider.pt" "$SETS/test.npz" "$OUT/eval-wider.md" "$SETS"
echo "wider: $OUT/eval-wider.md (against $TSURF/eval-two.md)"
