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
TSURF=${TSURF:-runs/tsurf}
SETS=${SETS:-$TSURF/two}
EVC=${EVC:-.venv/bin/evcatcher}
SHOTS=${SHOTS:-1600}
EPOCHS=${EPOCHS:-5}
FAST_SHOTS=$((SHOTS / 2))
WIDER=${WIDER:---set sensor_ranges.wall_mean=[0.05,0.7] --set sensor_ranges.threshold_on=[0.05,0.7] --set sensor_ranges.threshold_off=[0.05,0.7]}
SIDESPIN="--set launcher.spin_axis_tilt_min_deg=-25 --set launcher.spin_axis_tilt_max_deg=25"
FAST="--set launcher.speed_min_mps=13 --set launcher.speed_max_mps=20"
NOCAM="--set sensor_ranges.camera_offset_m=0 --set sensor_ranges.camera_rotation_deg=0"
NOCAM="$NOCAM --set sensor_ranges.focal_scale=1 --set sensor_ranges.principal_offset_px=0"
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
[ -f "$OUT/wider.pt" ] || $EVC train --samples "$OUT/train.npz" --samples "$OUT/train-fast.npz" \
  --val "$SETS/val.npz" --out "$OUT/wider.pt" \
  --epochs "$EPOCHS" --threads 2 --lr-schedule cosine --thickness-augment 0.5 --lr 3e-4 \
  --batch 32 --seed 0 --variant light --elapsed-input --coord-channels --ttc-from-impact \
  --no-progress | tee "$OUT/wider.log"
compare="--compare emulator=$SETS/emu40.npz --compare val=$SETS/val.npz"
for set in "$SETS"/ends-*.npz; do
  name=$(basename "$set" .npz)
  compare="$compare --compare ${name#ends-}=$set"
done
# shellcheck disable=SC2086
[ -f "$OUT/eval-wider.md" ] || $EVC eval --model "$OUT/wider.pt" --samples "$SETS/test.npz" \
  $compare --out "$OUT/eval-wider.md" >/dev/null
echo "wider: $OUT/eval-wider.md (against $TSURF/eval-two.md)"
