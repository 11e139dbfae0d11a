#!/usr/bin/env bash
# Adapting to a rig whose sensor lies outside the training ranges: fine-tune a model
# (`train --init`) on 20 and on 50 shots of that sensor and judge all three on its test shots.
#   MODEL=models/behi.pt [SETS="--set sensor_ranges.threshold_on=0.8 ..."] \
#     bash experiments/generalise/adapt.sh OUT
# Default sensor: contrast thresholds 0.7 (the ranges stop at 0.5) and a ball 1.4x the size
# (they stop at 1.25x), everything else nominal: a thinner, wider blob than any training shot.
# Per model: `evcatcher eval --compare` of its own test shots against the nominal set
# (MODEL_DATA's test.npz), and the full stack on the out-of-range sensor (demo, hardware).
set -euo pipefail
OUT=${1:?output folder}
MODEL=${MODEL:-models/behi.pt}
TEST=${TEST:-runs/model/test.npz}
EVC=${EVC:-.venv/bin/evcatcher}
EPOCHS=${EPOCHS:-6}
SETS=${SETS:-"--set sensor_ranges.others=\"nominal\" --set sensor_ranges.threshold_on=0.7 --set sensor_ranges.threshold_off=0.7 --set sensor_ranges.ball_radius_scale=1.4"}
DEMO_SHOTS=${DEMO_SHOTS:-20}
mkdir -p "$OUT"
# shellcheck disable=SC2086
$EVC dataset generate "$OUT/rig" --shots 50 --seed 21000 --force --jobs 2 $SETS
# shellcheck disable=SC2086
$EVC dataset generate "$OUT/rig-val" --shots 20 --seed 21500 --force $SETS
# shellcheck disable=SC2086
$EVC dataset generate "$OUT/rig-test" --shots 30 --seed 22000 --force $SETS
$EVC dataset samples "$OUT/rig" "$OUT/rig-50.npz"
$EVC dataset samples "$OUT/rig" "$OUT/rig-20.npz" --shots 0:20
$EVC dataset samples "$OUT/rig-val" "$OUT/rig-val.npz" --count 60
$EVC dataset samples "$OUT/rig-test" "$OUT/rig-test.npz" --count 60
# A few windows with no ball on the same sensor (a rig records these for free), so that
# fine-tuning on flights alone does not teach the presence head that a ball is always there.
# shellcheck disable=SC2086
$EVC dataset negatives "$OUT/rig-neg.npz" --windows 4 --seed 23000 $SETS
for n in 20 50; do
  $EVC train --samples "$OUT/rig-$n.npz" --samples "$OUT/rig-neg.npz" --val "$OUT/rig-val.npz" --out "$OUT/tuned-$n.pt" \
    --init "$MODEL" --epochs "$EPOCHS" --lr 1e-4 --lr-schedule cosine --batch 32 --seed 0 \
    --threads 2 --no-progress | tee "$OUT/tuned-$n.log"
  $EVC export "$OUT/tuned-$n.pt" "$OUT/tuned-$n.onnx"
done
ONNX=${MODEL%.pt}.onnx
: > "$OUT/demo.txt"
for name in base tuned-20 tuned-50; do
  if [ "$name" = base ]; then pt=$MODEL; onnx=$ONNX; else pt=$OUT/$name.pt; onnx=$OUT/$name.onnx; fi
  $EVC eval --model "$pt" --samples "$TEST" --compare "rig=$OUT/rig-test.npz" \
    --out "$OUT/eval-$name.md" >/dev/null
  # shellcheck disable=SC2086
  summary=$($EVC demo --shots "$DEMO_SHOTS" --seed 1 --mode hardware \
    --set infer.model_path="\"$onnx\"" --set sensor_ranges.enabled=true $SETS | grep -E "caught|error")
  printf '%s\n%s\n' "$name" "$summary" | tee -a "$OUT/demo.txt"
done
echo "reports: $OUT/eval-{base,tuned-20,tuned-50}.md, $OUT/demo.txt"
