#!/bin/bash
# BEHI against the event volume on an equal budget drawn from the shipped model's own data
# (docs/results.md, "Equal budget, the shipped recipe"): the first SHOTS (default 800) of the
# 4,800 training shots that `make model-data` generates, 30 inputs per shot as the shipped
# model, the shipped network flags, 10 epochs on one thread each, side by side; the shipped
# model's 60 validation and 60 test shots. The two-channel BEHI (crop + recent events) is the
# shipped model's input. About 45 minutes on 2 CPU cores; the volume's training set takes
# SHOTS x 0.6 MB x 30 of memory (15.7 GB at 800 shots), its test set 2.4 GB.
#   bash models/baselines-equal.sh [OUT]        (default runs/baselines-equal)
set -eu
cd "$(dirname "$0")/.."
E=.venv/bin/evcatcher
D=${MODEL_DATA:-runs/model}
B=${1:-runs/baselines-equal}
SHOTS=${SHOTS:-800}
mkdir -p "$B"
[ -f "$D/train/manifest.json" ] || make model-data
FLAGS="--epochs 10 --lr 3e-4 --batch 32 --seed 0 --threads 1 --variant light --elapsed-input --coord-channels --ttc-from-impact --no-progress"
for r in behi volume; do
  [ -f "$B/train_$r.npz" ] || $E dataset samples "$D/train" "$B/train_$r.npz" --representation $r --shots "0:$SHOTS"
  [ -f "$B/val_$r.npz" ] || $E dataset samples "$D/val" "$B/val_$r.npz" --representation $r
  [ -f "$B/test_$r.npz" ] || $E dataset samples "$D/test" "$B/test_$r.npz" --representation $r --count 60
done
train() { [ -f "$B/$1.pt" ] || $E train --samples "$B/train_$1.npz" --val "$B/val_$1.npz" --out "$B/$1.pt" $FLAGS; }
( train volume ) &
( train behi ) &
wait
args=()
for r in behi volume; do
  args+=(--model "$B/$r.pt" --samples "$B/test_$r.npz")
done
$E eval --threads 2 "${args[@]}" --out "$B/report.md" --set estimate.motion_model='"drag"'
