#!/usr/bin/env bash
# Whether a coarse time surface holds the TTC across sensors better than the shipped input:
# `surface`, BEHIs with one recent channel per age of AGES (behi.recent_s, docs/perception.md:
# when each pixel last fired, so the ball's growth over time shows beside its size); `two`, the
# shipped two channels (the BEHI since the trigger and the last 20 ms). Both trained from
# scratch with the shipped network flags (no negatives, no presence head) for EPOCHS epochs on
# the same drawn-sensor shots (SRC/train and SRC/train-fast, e.g. experiments/generalise/
# camera.sh's), validated on the drawn-sensor validation shots, and judged by `evcatcher eval
# --compare` on the nominal test set, the independent emulator's shots and the sensor range
# ends (experiments/sensor_ranges/extremes.sh). About 12 min of training per model on 2 cores
# at 2,400 shots.
#   [SRC=runs/camera] [EPOCHS=5] [AGES="[0.01, 0.02, 0.04, 0.08]"] bash experiments/generalise/timesurface.sh OUT
set -euo pipefail
OUT=${1:?output folder}
SRC=${SRC:-runs/camera}
EPOCHS=${EPOCHS:-5}
AGES=${AGES:-[0.01, 0.02, 0.04, 0.08]}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
mkdir -p "$OUT/two" "$OUT/surface"
# Every set as each arm's BEHIs: the training and validation shots 30 BEHIs each, the judged
# ones their whole flight.
sample() {  # arm dataset out.npz count
  local set=()
  [ "$1" = surface ] && set=(--set "behi.recent_s=$AGES")
  [ -f "$3" ] || $EVC dataset samples "$2" "$3" --count "$4" "${set[@]}" >/dev/null
}
for arm in two surface; do
  sample "$arm" "$SRC/train" "$OUT/$arm/train.npz" 30
  sample "$arm" "$SRC/train-fast" "$OUT/$arm/train-fast.npz" 30
  sample "$arm" "$DATA/val" "$OUT/$arm/val.npz" 30
  sample "$arm" "$DATA/test" "$OUT/$arm/test.npz" 60
  sample "$arm" "$EMU/emu40" "$OUT/$arm/emu40.npz" 60
  for end in "$ENDS"/*/; do
    sample "$arm" "$end" "$OUT/$arm/ends-$(basename "$end").npz" 60
  done
  # shellcheck disable=SC2086
  [ -f "$OUT/$arm.pt" ] || $EVC train --samples "$OUT/$arm/train.npz" \
    --samples "$OUT/$arm/train-fast.npz" --val "$OUT/$arm/val.npz" --out "$OUT/$arm.pt" \
    --epochs "$EPOCHS" $SCRATCH | tee "$OUT/$arm.log"
  judge "$OUT/$arm.pt" "$OUT/$arm/test.npz" "$OUT/eval-$arm.md" "$OUT/$arm"
  echo "$arm: $OUT/eval-$arm.md"
done
