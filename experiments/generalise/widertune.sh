#!/usr/bin/env bash
# Whether fine-tuning the shipped model on sensors drawn past the documented range ends holds
# its TTC at those ends: `wider`, the shipped model fine-tuned for EPOCHS epochs on SHOTS shots
# at 7-13 m/s and SHOTS/2 at 13-20 m/s drawn as its training shots are (sensors, look, camera,
# sidespin) but with WIDER's ranges in place of [sensor_ranges]' own. Its control is camera.sh's
# `control` (the same fine-tuning on as many of the shipped model's own training shots):
# compare OUT/eval-wider.md with CAMERA/eval-control.md. Judged as camera.sh judges. About 15
# min of simulation and 10-12 min of fine-tuning on 2 cores at SHOTS=1600.
#   [MODEL=models/behi.pt] [SHOTS=1600] [EPOCHS=2] [WIDER="--set ..."] bash experiments/generalise/widertune.sh OUT
set -euo pipefail
OUT=${1:?output folder}
MODEL=${MODEL:-models/behi.pt}
DATA=${MODEL_DATA:-runs/model}
ENDS=${ENDS:-runs/sensor-extremes}
EMU=${EMU:-runs/emulate}
EVC=${EVC:-.venv/bin/evcatcher}
SHOTS=${SHOTS:-1600}
EPOCHS=${EPOCHS:-2}
FAST_SHOTS=$((SHOTS / 2))
WIDER=${WIDER:---set sensor_ranges.wall_mean=[0.05,0.7] --set sensor_ranges.threshold_on=[0.04,0.7] --set sensor_ranges.threshold_off=[0.04,0.7]}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
mkdir -p "$OUT"
# shellcheck disable=SC2086
[ -f "$OUT/train.npz" ] || {
  $EVC dataset generate "$OUT/train" --shots "$SHOTS" --seed 1000 --force --jobs 2 $SIDESPIN $WIDER
  $EVC dataset samples "$OUT/train" "$OUT/train.npz"
}
# shellcheck disable=SC2086
[ -f "$OUT/train-fast.npz" ] || {
  $EVC dataset generate "$OUT/train-fast" --shots "$FAST_SHOTS" --seed 1500 --force --jobs 2 \
    $SIDESPIN $FAST $WIDER
  $EVC dataset samples "$OUT/train-fast" "$OUT/train-fast.npz"
}
[ -f "$OUT/wider.pt" ] || $EVC train --init "$MODEL" --out "$OUT/wider.pt" \
  --samples "$OUT/train.npz" --samples "$OUT/train-fast.npz" --samples "$DATA/neg-train.npz" \
  --val "$DATA/val.npz" --val "$DATA/val-fast.npz" --val "$DATA/neg-val.npz" \
  --epochs "$EPOCHS" --lr 1e-4 --lr-schedule cosine --batch 32 --seed 0 --threads 2 \
  --thickness-augment 0.5 --no-progress | tee "$OUT/wider.log"
compare="--compare emulator=$EMU/emu40.npz --compare nominal-fast=$DATA/test-fast.npz"
compare="$compare --compare val=$DATA/val.npz --compare val-fast=$DATA/val-fast.npz"
for set in "$ENDS"/*.npz; do
  compare="$compare --compare $(basename "$set" .npz)=$set"
done
# shellcheck disable=SC2086
[ -f "$OUT/eval-wider.md" ] || $EVC eval --model "$OUT/wider.pt" --samples "$DATA/test.npz" \
  $compare --negatives "$DATA/neg-test.npz" --out "$OUT/eval-wider.md" >/dev/null
echo "wider: $OUT/eval-wider.md (against ${CAMERA:-runs/camera}/eval-control.md)"
