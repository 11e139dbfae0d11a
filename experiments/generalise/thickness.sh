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
MODEL=${MODEL:-models/behi.pt}
DATA=${MODEL_DATA:-runs/model}
ENDS=${ENDS:-runs/sensor-extremes}
EMU=${EMU:-runs/emulate}
EVC=${EVC:-.venv/bin/evcatcher}
EPOCHS=${EPOCHS:-2}
SHARE=${SHARE:-0.5}
mkdir -p "$OUT"
models="base plain thick control"
[ -f "$OUT/plain/behi.pt" ] || make -o model-data -o setup model MODEL_DATA="$DATA" \
  MODEL_OUT="$OUT/plain" MODEL_REPORTS="$OUT/plain" MODEL_EXTRA="--thickness-augment 0"
for name in thick control; do
  share=$SHARE; [ "$name" = control ] && share=0
  [ -f "$OUT/$name.pt" ] || $EVC train --init "$OUT/plain/behi.pt" --out "$OUT/$name.pt" \
    --samples "$DATA/train.npz" --samples "$DATA/train-fast.npz" --samples "$DATA/neg-train.npz" \
    --val "$DATA/val.npz" --val "$DATA/val-fast.npz" --val "$DATA/neg-val.npz" \
    --epochs "$EPOCHS" --lr 1e-4 --lr-schedule cosine --batch 32 --seed 0 --threads 2 \
    --thickness-augment "$share" --no-progress | tee "$OUT/$name.log"
done
compare="--compare emulator=$EMU/emu40.npz --compare emulator-fast=$EMU/emu40-fast.npz"
compare="$compare --compare nominal-fast=$DATA/test-fast.npz"
# The drawn-sensor validation shots (30 BEHIs each: the hardware mode's figures hold there).
compare="$compare --compare val=$DATA/val.npz --compare val-fast=$DATA/val-fast.npz"
for set in "$ENDS"/*.npz; do
  compare="$compare --compare $(basename "$set" .npz)=$set"
done
for name in $models; do
  pt=$OUT/$name.pt; [ "$name" = base ] && pt=$MODEL; [ "$name" = plain ] && pt=$OUT/plain/behi.pt
  [ -f "$OUT/eval-$name.md" ] && continue  # judged before: delete the report to judge again
  # shellcheck disable=SC2086
  $EVC eval --model "$pt" --samples "$DATA/test.npz" $compare \
    --negatives "$DATA/neg-test.npz" --out "$OUT/eval-$name.md" >/dev/null
  echo "$name: $OUT/eval-$name.md"
done
