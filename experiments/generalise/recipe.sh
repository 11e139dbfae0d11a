# Sourced by the experiments of this folder: the shipped recipe's flight and camera settings
# and its from-scratch training flags (Makefile `model`), without negatives or presence head.
# shellcheck shell=bash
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
