#!/usr/bin/env bash
# What the share of 13-20 m/s shots in training does: `fast2`, timesurface.sh's two-channel
# model (1,600 shots at 7-13 m/s, 800 at 13-20, drawn sensors) trained again with its 13-20 m/s
# shots taken twice (1,600 and 1,600), the same recipe and seed; both judged by `evcatcher eval
# --compare` on the nominal test set, the 13-20 m/s test set and the independent emulator's
# shots at both speeds. Needs experiments/generalise/timesurface.sh's `two` folder. About 13
# min of training on 2 cores.
#   [TSURF=runs/tsurf] [DATA=runs/model] [EMU=runs/emulate] bash experiments/generalise/fastshare.sh OUT
set -euo pipefail
OUT=${1:?output folder}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
T=$TSURF/two
mkdir -p "$OUT"
train_two "$OUT/fast2.pt" --samples "$T/train-fast.npz"
for model in "$TSURF/two.pt" "$OUT/fast2.pt"; do
  name=$(basename "$model" .pt)
  [ -f "$OUT/eval-$name.md" ] || $EVC eval --model "$model" --samples "$T/test.npz" \
    --compare "fast=$DATA/test-fast.npz" --compare "emufast=$EMU/emu40-fast.npz" \
    --compare "emulator=$T/emu40.npz" --out "$OUT/eval-$name.md" >/dev/null
  echo "$name: $OUT/eval-$name.md"
done
