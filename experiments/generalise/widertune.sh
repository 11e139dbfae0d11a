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
SHOTS=${SHOTS:-1600}
EPOCHS=${EPOCHS:-2}
WIDER=${WIDER:---set sensor_ranges.wall_mean=[0.05,0.7] --set sensor_ranges.threshold_on=[0.04,0.7] --set sensor_ranges.threshold_off=[0.04,0.7]}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
mkdir -p "$OUT"
# shellcheck disable=SC2086
draw_shots "$OUT" "$SHOTS" $WIDER
tune "$MODEL" "$OUT/wider.pt" 0.5 "$OUT/train.npz" "$OUT/train-fast.npz"
judge_tuned "$OUT/wider.pt" "$OUT/eval-wider.md"
echo "wider: $OUT/eval-wider.md (against ${CAMERA:-runs/camera}/eval-control.md)"
