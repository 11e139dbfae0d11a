#!/usr/bin/env bash
# What drawing the camera's pose and intrinsics per training shot costs a rig whose camera is
# as calibrated. The shipped recipe draws them from `[sensor_ranges]` (camera_offset_m,
# camera_rotation_deg, focal_scale, principal_offset_px: docs/simulator.md), which the network
# cannot see in a BEHI. `nocam`: the shipped model fine-tuned for EPOCHS epochs on SHOTS shots
# at 7-13 m/s and SHOTS/2 at 13-20 m/s drawn as its training shots are (sensors, look,
# sidespin) but with the camera as calibrated; `control`: the same fine-tuning on as many of
# its own training shots (the first SHOTS of runs/model/train, SHOTS/2 of train-fast: camera
# drawn). Both judged by `evcatcher eval --compare` on the nominal test set, the drawn-sensor
# validation shots (camera drawn), the independent emulator's shots and the sensor range ends
# (experiments/sensor_ranges/extremes.sh). About 15 min of simulation and 10-12 min per
# fine-tuning on 2 cores at SHOTS=1600.
#   [MODEL=models/behi.pt] [SHOTS=1600] [EPOCHS=2] bash experiments/generalise/camera.sh OUT
set -euo pipefail
OUT=${1:?output folder}
PY=${PY:-.venv/bin/python}
SHOTS=${SHOTS:-1600}
EPOCHS=${EPOCHS:-2}
FAST_SHOTS=$((SHOTS / 2))
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
mkdir -p "$OUT"
# shellcheck disable=SC2086
draw_shots "$OUT" "$SHOTS" $NOCAM
for split in train train-fast; do
  n=$SHOTS; [ "$split" = train-fast ] && n=$FAST_SHOTS
  [ -f "$OUT/control-$split.npz" ] || $PY -c "
import sys
from shared.sampleset import load_sampleset, save_sampleset
save_sampleset(sys.argv[2], load_sampleset(sys.argv[1]).subset(range(int(sys.argv[3]))))
" "$DATA/$split.npz" "$OUT/control-$split.npz" "$n"
done
for name in nocam control; do
  prefix=""; [ "$name" = control ] && prefix="control-"
  tune "$MODEL" "$OUT/$name.pt" 0.5 "$OUT/${prefix}train.npz" "$OUT/${prefix}train-fast.npz"
done
for name in nocam control; do
  [ -f "$OUT/eval-$name.md" ] && continue  # judged before: delete the report to judge again
  judge_tuned "$OUT/$name.pt" "$OUT/eval-$name.md"
  echo "$name: $OUT/eval-$name.md"
done
