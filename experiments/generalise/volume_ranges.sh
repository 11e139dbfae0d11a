#!/usr/bin/env bash
# Which input holds the TTC across sensors: the event volume (10 bins per polarity, event
# counts) against the shipped two-channel BEHI, both trained from scratch on the same
# drawn-sensor shots (the first SHOTS of the shipped recipe's training set, 30 inputs each),
# the same flags (no negatives, no presence head, no thickness augmentation: it is for binary
# inputs), validated on the first 40 drawn-sensor validation shots, and judged by `evcatcher
# eval --compare` on the nominal test set, the independent emulator's shots and the sensor
# range ends in ENDS_LIST, every set at 30 inputs a shot (300 ms). The volume's inputs take
# 0.66 MB each in memory: SHOTS = 400 is 7.9 GB for its training set; its sets are removed
# after its report. About 25 min on 2 cores.
#   [SHOTS=400] [EPOCHS=10] [ENDS_LIST="wall_mean_lo ..."] bash experiments/generalise/volume_ranges.sh OUT
set -euo pipefail
OUT=${1:?output folder}
SHOTS=${SHOTS:-400}
EPOCHS=${EPOCHS:-10}
ENDS_LIST=${ENDS_LIST:-wall_mean_lo wall_mean_hi threshold_on_hi}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
FLAGS="--epochs $EPOCHS --threads 2 --lr-schedule cosine --lr 3e-4 --batch 32 --seed 0"
FLAGS="$FLAGS --variant light --elapsed-input --coord-channels --ttc-from-impact --no-progress"
for arm in behi volume; do
  dir=$OUT/$arm
  mkdir -p "$dir"
  sample() {  # dataset out.npz [--shots A:B]
    [ -f "$2" ] || $EVC dataset samples "$1" "$2" --representation "$arm" --count 30 "${@:3}" >/dev/null
  }
  sample "$DATA/train" "$dir/train.npz" --shots "0:$SHOTS"
  sample "$DATA/val" "$dir/val.npz" --shots 0:40
  sample "$DATA/test" "$dir/test.npz"
  sample "$EMU/emu40" "$dir/emu40.npz"
  compare=(--compare "emulator=$dir/emu40.npz")
  for end in $ENDS_LIST; do
    sample "$ENDS/$end" "$dir/$end.npz"
    compare+=(--compare "$end=$dir/$end.npz")
  done
  # shellcheck disable=SC2086
  [ -f "$dir/model.pt" ] || $EVC train --samples "$dir/train.npz" --val "$dir/val.npz" \
    --out "$dir/model.pt" $FLAGS > "$dir/train.log"
  $EVC eval --threads 2 --model "$dir/model.pt" --samples "$dir/test.npz" "${compare[@]}" \
    --out "$dir/report.md" > /dev/null
  grep -E "TTC bias at|deadline \+ drag: impact|hardware: impact|ball x per" "$dir/report.md"
  [ "$arm" = volume ] && rm -f "$dir"/*.npz
done
