#!/usr/bin/env bash
# Auto-labels against true labels for training: 800 simulated shots (7-20 m/s, sidespin
# +-20 deg, sensor drawn from [sensor_ranges], camera as calibrated) labelled by
# `dataset autolabel`; two models trained from scratch with the shipped recipe on the shots it
# labelled, one with its labels and one with the generator's labels of the same shots, judged
# by `evcatcher eval` on the shipped model's test sets and by the full stack (demo, 60 shots
# at 7-20 m/s; hardware, and deadline on the drag clock).
#   bash experiments/bringup/labels800.sh [OUT] [SHOTS]      (default runs/labels800, 800)
# EPOCHS (default 10) sets the training length of both models; DATA the folder of the
# shipped model's sample sets (`make model-data`: validation, negatives, test sets). Each
# step is skipped when its output is there, so an interrupted run goes on where it stopped.
set -euo pipefail
cd "$(dirname "$0")/../.."
D=${1:-runs/labels800}
SHOTS=${2:-800}
EPOCHS=${EPOCHS:-10}
DATA=${DATA:-runs/model}
EVC=.venv/bin/evcatcher
PY=.venv/bin/python
SETS="--set launcher.speed_max_mps=20 --set launcher.spin_axis_tilt_min_deg=-20 \
--set launcher.spin_axis_tilt_max_deg=20 --set sensor_ranges.camera_offset_m=0 \
--set sensor_ranges.camera_rotation_deg=0 --set sensor_ranges.focal_scale=1 \
--set sensor_ranges.principal_offset_px=0"
mkdir -p "$D"
if [ ! -f "$D/cal/manifest.json" ]; then
  # shellcheck disable=SC2086
  $EVC dataset generate "$D/cal" --shots "$SHOTS" --seed 16000 --force --jobs 2 $SETS
fi
if [ ! -f "$D/auto/autolabel.json" ]; then
  $EVC dataset autolabel "$D/cal" "$D/auto" --force | tee "$D/autolabel.txt"
fi
[ -f "$D/all.npz" ] || $EVC dataset samples "$D/cal" "$D/all.npz"
# Both label sets of the shots autolabel labelled, on the same inputs (a shot's BEHIs depend
# on its events and trigger only): the generator's labels, and the auto-labels read from the
# labelled dataset at each input's time, as `dataset samples` of it would read them.
if [ ! -f "$D/auto.npz" ]; then
  $PY - "$D" <<'PY'
import json, sys
from pathlib import Path
import numpy as np
from services.sensor.dataset.format import labels_at, open_dataset
from shared.sampleset import load_sampleset, save_sampleset
d = Path(sys.argv[1])
shots = json.loads((d / "auto" / "autolabel.json").read_text())["shots"]
labelled = [e for e in shots if e["status"] == "labelled"]
true = load_sampleset(d / "all.npz").subset([e["input_index"] for e in labelled])
save_sampleset(d / "true.npz", true)
auto = open_dataset(d / "auto")
for k, entry in enumerate(labelled):
    record = auto.shot(entry["index"])
    rows = np.flatnonzero(true.shot == k)
    t_us = record.trigger_us + np.round(true.t_s[rows] * 1e6).astype(np.int64)
    true.x_m[rows], true.ttc_s[rows] = labels_at(record, t_us)
    true.impact_x_m[k] = record.impact_x_m
    true.impact_t_s[k] = (record.impact_t_us - record.trigger_us) * 1e-6
save_sampleset(d / "auto.npz", true)
print(f"true.npz, auto.npz: {len(labelled)} shots of {len(shots)}")
PY
fi
for labels in auto true; do
  if [ ! -f "$D/$labels.onnx" ]; then
    $EVC train --samples "$D/$labels.npz" --samples "$DATA/neg-train.npz" \
      --val "$DATA/val.npz" --val "$DATA/val-fast.npz" --val "$DATA/neg-val.npz" \
      --out "$D/$labels.pt" --epochs "$EPOCHS" --threads 2 --lr-schedule cosine \
      --presence-head --lr 3e-4 --batch 32 --seed 0 --variant light --elapsed-input \
      --coord-channels --ttc-from-impact --no-progress | tee "$D/train-$labels.log"
    $EVC export "$D/$labels.pt" "$D/$labels.onnx"
  fi
  [ -f "$D/eval-$labels.md" ] || $EVC eval --model "$D/$labels.pt" --samples "$DATA/test.npz" \
    --compare "fast=$DATA/test-fast.npz" --negatives "$DATA/neg-test.npz" \
    --out "$D/eval-$labels.md" >/dev/null
done
: > "$D/demo.txt"
for labels in auto true; do
  for mode in hardware deadline; do
    # shellcheck disable=SC2046
    summary=$($EVC demo --shots 60 --seed 1 --mode "$mode" --speed 7 20 \
      --set infer.model_path="\"$D/$labels.onnx\"" \
      $([ "$mode" = deadline ] && echo --set estimate.motion_model='"drag"') | grep -E "caught|error")
    printf '%s %s\n%s\n' "$labels" "$mode" "$summary" | tee -a "$D/demo.txt"
  done
done
echo "reports: $D/autolabel.txt, $D/eval-{auto,true}.md, $D/demo.txt"
