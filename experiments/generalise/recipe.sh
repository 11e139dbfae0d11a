# Sourced by the experiments of this folder: their inputs, the shipped recipe's flight and
# camera settings and its from-scratch training flags (Makefile `model`, without negatives or
# presence head), and the steps they share: drawing shots, fine-tuning, judging.
# shellcheck shell=bash
# The inputs the scripts read, each overridable from the environment: the model a fine-tuning
# starts from, the shipped recipe's data (`make model-data`), the sensor range ends
# (experiments/sensor_ranges/extremes.sh), the independent emulator's shots, the command.
MODEL=${MODEL:-models/behi.pt}
DATA=${MODEL_DATA:-runs/model}
ENDS=${ENDS:-runs/sensor-extremes}
EMU=${EMU:-runs/emulate}
EVC=${EVC:-.venv/bin/evcatcher}
# timesurface.sh's output, whose two-channel arm (`two`) later experiments train beside.
TSURF=${TSURF:-runs/tsurf}
SIDESPIN="--set launcher.spin_axis_tilt_min_deg=-25 --set launcher.spin_axis_tilt_max_deg=25"
FAST="--set launcher.speed_min_mps=13 --set launcher.speed_max_mps=20"
# The camera as calibrated (no pose or intrinsics drawn per shot).
NOCAM="--set sensor_ranges.camera_offset_m=0 --set sensor_ranges.camera_rotation_deg=0"
NOCAM="$NOCAM --set sensor_ranges.focal_scale=1 --set sensor_ranges.principal_offset_px=0"
SCRATCH="--threads 2 --lr-schedule cosine --thickness-augment 0.5 --lr 3e-4 --batch 32 --seed 0"
SCRATCH="$SCRATCH --variant light --elapsed-input --coord-channels --ttc-from-impact --no-progress"

# judge MODEL TEST REPORT SETS_DIR [--compare ...]: `evcatcher eval` of MODEL on TEST beside the
# emulator's shots, the validation shots and the range ends of SETS_DIR (emu40.npz, val.npz,
# ends-*.npz), and any further --compare arguments.
judge() {
  local model=$1 test=$2 out=$3 sets=$4
  shift 4
  local compare=(--compare "emulator=$sets/emu40.npz" --compare "val=$sets/val.npz" "$@")
  local set name
  for set in "$sets"/ends-*.npz; do
    [ -e "$set" ] || continue  # no range ends there
    name=$(basename "$set" .npz)
    compare+=(--compare "${name#ends-}=$set")
  done
  [ -f "$out" ] || $EVC eval --model "$model" --samples "$test" "${compare[@]}" --out "$out" >/dev/null
}

# draw_shots OUT SHOTS [--set ...]: OUT/train.npz, SHOTS shots at 7-13 m/s (seed 1000), and
# OUT/train-fast.npz, SHOTS/2 at 13-20 m/s (seed 1500), drawn with the recipe's sidespin and
# the given settings; each kept where it is there already.
draw_shots() {
  local out=$1 shots=$2
  shift 2
  [ -f "$out/train.npz" ] || {
    # shellcheck disable=SC2086
    $EVC dataset generate "$out/train" --shots "$shots" --seed 1000 --force --jobs 2 $SIDESPIN "$@"
    $EVC dataset samples "$out/train" "$out/train.npz"
  }
  [ -f "$out/train-fast.npz" ] || {
    # shellcheck disable=SC2086
    $EVC dataset generate "$out/train-fast" --shots "$((shots / 2))" --seed 1500 --force \
      --jobs 2 $SIDESPIN $FAST "$@"
    $EVC dataset samples "$out/train-fast" "$out/train-fast.npz"
  }
}

# judge_tuned MODEL OUT [--compare ...]: `evcatcher eval` of a fine-tuned MODEL on DATA's
# nominal test set beside the emulator's shots (EMU/emu40.npz), any further --compare
# arguments, DATA's 13-20 m/s test set and validation shots and every range end of ENDS, with
# DATA's negatives; kept where OUT is there.
judge_tuned() {
  local model=$1 out=$2
  shift 2
  local compare=(--compare "emulator=$EMU/emu40.npz" "$@" --compare "nominal-fast=$DATA/test-fast.npz")
  compare+=(--compare "val=$DATA/val.npz" --compare "val-fast=$DATA/val-fast.npz")
  local set
  for set in "$ENDS"/*.npz; do
    compare+=(--compare "$(basename "$set" .npz)=$set")
  done
  [ -f "$out" ] || $EVC eval --model "$model" --samples "$DATA/test.npz" "${compare[@]}" \
    --negatives "$DATA/neg-test.npz" --out "$out" >/dev/null
}

# tune INIT OUT THICKNESS SAMPLES...: INIT fine-tuned for the caller's EPOCHS epochs into OUT
# (its log beside it, OUT without .pt + .log) on the SAMPLES and DATA's negatives, validated
# on DATA's validation shots, with `--thickness-augment THICKNESS` (the shipped recipe's 0.5),
# as every fine-tuning of this folder is; kept where OUT is there.
tune() {
  local init=$1 out=$2 thickness=$3
  shift 3
  local samples=() set
  for set in "$@"; do
    samples+=(--samples "$set")
  done
  [ -f "$out" ] || $EVC train --init "$init" --out "$out" "${samples[@]}" \
    --samples "$DATA/neg-train.npz" \
    --val "$DATA/val.npz" --val "$DATA/val-fast.npz" --val "$DATA/neg-val.npz" \
    --epochs "$EPOCHS" --lr 1e-4 --lr-schedule cosine --batch 32 --seed 0 --threads 2 \
    --thickness-augment "$thickness" --no-progress | tee "${out%.pt}.log"
}

# train_two OUT.pt [ARGS...]: from scratch as timesurface.sh's `two` arm (its training and
# validation shots in TSURF/two, 5 epochs, SCRATCH), ARGS after SCRATCH's flags (a later flag
# wins; more --samples add to its two), the log beside it (OUT without .pt + .log); kept where
# OUT is there.
train_two() {
  local out=$1
  shift
  # shellcheck disable=SC2086
  [ -f "$out" ] || $EVC train --samples "$TSURF/two/train.npz" \
    --samples "$TSURF/two/train-fast.npz" --val "$TSURF/two/val.npz" --out "$out" --epochs 5 \
    $SCRATCH "$@" | tee "${out%.pt}.log"
}
