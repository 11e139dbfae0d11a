#!/usr/bin/env bash
# What drawing the ball a pixel thicker or thinner in training (`train --thickness-augment`,
# in the shipped recipe at 0.5) does to the TTC across sensors. `plain`: the shipped recipe
# without it (`make model MODEL_EXTRA="--thickness-augment 0"`, on MODEL_DATA, about 50 min on
# 2 cores); `thick`: `plain` fine-tuned for EPOCHS epochs with it at SHARE; `control`: the
# same fine-tuning without it; `base`: the shipped model (the recipe with it, from scratch).
# All judged by `evcatcher eval --compare` on the nominal test set, the sensor range ends
# (experiments/sensor_ranges/extremes.sh), the independent emulator's shots (runs/emulate,
# `dataset emulate`) and the drawn-sensor validation shots. The two fine-tunings take about
# 22 min each on 2 cores.
#   [MODEL=models/behi.pt] [EPOCHS=2] [SHARE=0.5] bash experiments/generalise/thickness.sh OUT
set -euo pipefail
OUT=${1:?output folder}
EPOCHS=${EPOCHS:-2}
SHARE=${SHARE:-0.5}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
mkdir -p "$OUT"
models="base plain thick control"
[ -f "$OUT/plain/behi.pt" ] || make -o model-data -o setup model MODEL_DATA="$DATA" \
  MODEL_OUT="$OUT/plain" MODEL_REPORTS="$OUT/plain" MODEL_EXTRA="--thickness-augment 0"
for name in thick control; do
  share=$SHARE; [ "$name" = control ] && share=0
  tune "$OUT/plain/behi.pt" "$OUT/$name.pt" "$share" "$DATA/train.npz" "$DATA/train-fast.npz"
done
for name in $models; do
  pt=$OUT/$name.pt; [ "$name" = base ] && pt=$MODEL; [ "$name" = plain ] && pt=$OUT/plain/behi.pt
  [ -f "$OUT/eval-$name.md" ] && continue  # judged before: delete the report to judge again
  judge_tuned "$pt" "$OUT/eval-$name.md" --compare "emulator-fast=$EMU/emu40-fast.npz"
  echo "$name: $OUT/eval-$name.md"
done
