#!/usr/bin/env bash
# What the background-activity filter (`behi.noise_filter_us`) gives a model trained with it.
# `filtered`: the shipped model fine-tuned for EPOCHS epochs on SHOTS shots at 7-13 m/s and
# SHOTS/2 at 13-20 m/s (the recipe's seeds and sidespin, sensors drawn from [sensor_ranges])
# with the filter at FILTER_US; `gated`: the same with the filter only in shots whose
# background activity reaches GATE_HZ (`behi.noise_filter_min_hz`); `control`: the same
# fine-tuning on the same shots without it.
# Each judged by `evcatcher eval --compare` on sets built its own way from the same shots: the
# nominal test sets at 7-13 and 13-20 m/s, the independent emulator's 40 shots, the range ends
# of ENDS_PARAMS (30 shots each, the others nominal) and 100 negative windows per kind.
#   [SHOTS=800] [EPOCHS=2] [FILTER_US=2000] [GATE_HZ=0.15] [ENDS_PARAMS="..."] \
#     bash experiments/generalise/filter.sh OUT
# OUT/eval-{control,filtered,gated}.md, and the shipped model served on each arm's sets
# without retraining, OUT/eval-shipped{,-filtered,-gated}.md; every step kept where its output
# is there.
set -euo pipefail
OUT=${1:?output folder}
SHOTS=${SHOTS:-800}
EPOCHS=${EPOCHS:-2}
FILTER_US=${FILTER_US:-2000}
GATE_HZ=${GATE_HZ:-0.15}
ENDS_PARAMS=${ENDS_PARAMS:-background_activity_hz threshold_on wall_mean ball_radius_scale}
# shellcheck source=experiments/generalise/recipe.sh
. "$(dirname "$0")/recipe.sh"
D=$OUT/shots
mkdir -p "$D"

# gen NAME ARGS...: the dataset D/NAME (`dataset generate` or, with `emulate` first, `dataset
# emulate`), kept where it is there.
gen() {
  local name=$1
  shift
  [ -f "$D/$name/manifest.json" ] && return
  if [ "$1" = emulate ]; then
    shift
    $EVC dataset emulate "$D/$name" --force "$@" >/dev/null
  else
    $EVC dataset generate "$D/$name" --force "$@" >/dev/null
  fi
}

ARMS="control filtered gated"
# arm_settings ARM: the [behi] settings of an arm's inputs.
arm_settings() {
  case $1 in
    control) echo "--set behi.noise_filter_us=0" ;;
    filtered) echo "--set behi.noise_filter_us=$FILTER_US" ;;
    gated) echo "--set behi.noise_filter_us=$FILTER_US --set behi.noise_filter_min_hz=$GATE_HZ" ;;
  esac
}

# samples NAME [ARGS...]: D/NAME's inputs as each arm draws them, OUT/ARM/NAME.npz.
samples() {
  local name=$1 arm
  shift
  for arm in $ARMS; do
    # shellcheck disable=SC2046
    [ -f "$OUT/$arm/$name.npz" ] || $EVC dataset samples "$D/$name" "$OUT/$arm/$name.npz" "$@" \
      $(arm_settings "$arm") >/dev/null
  done
}

# negatives NAME ARGS...: negative windows as each arm draws them, as samples.
negatives() {
  local name=$1 arm
  shift
  for arm in $ARMS; do
    # shellcheck disable=SC2046
    [ -f "$OUT/$arm/$name.npz" ] || $EVC dataset negatives "$OUT/$arm/$name.npz" "$@" \
      $(arm_settings "$arm") >/dev/null
  done
}

for arm in $ARMS; do mkdir -p "$OUT/$arm"; done
# The judging sets first (Makefile model-data's test sets, the emulator's of docs/results.md).
gen test --shots 60 --seed 3000 --nominal-sensor
# shellcheck disable=SC2086
gen test-fast --shots 60 --seed 3500 --nominal-sensor $FAST
gen emu40 emulate --shots 40 --seed 15 --speed 7 13
for set in test test-fast emu40; do samples "$set" --count 60; done
negatives neg-test --windows 100 --seed 3 --nominal-sensor --kinds no_ball,still,noise,crossing
ends=()
for p in $ENDS_PARAMS; do
  read -r lo hi < <(.venv/bin/python -c \
    "from shared.config import SensorRangeSettings as S; print(*getattr(S(), '$p'))")
  for end in lo hi; do
    value=$lo; [ "$end" = hi ] && value=$hi
    gen "${p}_$end" --shots 30 --seed 3000 --jobs 2 --set sensor_ranges.others=nominal \
      --set "sensor_ranges.$p=$value"
    samples "${p}_$end" --count 60
    ends+=("${p}_$end")
  done
done
# Training and validation shots (the recipe's seeds), and negatives.
# shellcheck disable=SC2086
gen train --shots "$SHOTS" --seed 1000 --jobs 2 $SIDESPIN
# shellcheck disable=SC2086
gen train-fast --shots "$((SHOTS / 2))" --seed 1500 --jobs 2 $SIDESPIN $FAST
# shellcheck disable=SC2086
gen val --shots 80 --seed 2000 --jobs 2 $SIDESPIN
# shellcheck disable=SC2086
gen val-fast --shots 40 --seed 2500 --jobs 2 $SIDESPIN $FAST
for set in train train-fast val val-fast; do samples "$set"; done
negatives neg-train --windows 100 --seed 13000
negatives neg-val --windows 20 --seed 14000

# judge MODEL ARM REPORT: MODEL on ARM's sets.
judge_on() {
  local model=$1 S=$OUT/$2 report=$3
  local compare=(--compare "emulator=$S/emu40.npz" --compare "nominal-fast=$S/test-fast.npz")
  local end
  for end in "${ends[@]}"; do compare+=(--compare "$end=$S/$end.npz"); done
  [ -f "$report" ] || $EVC eval --model "$model" --samples "$S/test.npz" "${compare[@]}" \
    --negatives "$S/neg-test.npz" --out "$report" >/dev/null
  echo "$report"
}
# The shipped model, served as each arm draws its inputs.
judge_on "$MODEL" control "$OUT/eval-shipped.md"
judge_on "$MODEL" filtered "$OUT/eval-shipped-filtered.md"
judge_on "$MODEL" gated "$OUT/eval-shipped-gated.md"
for arm in $ARMS; do
  S=$OUT/$arm
  [ -f "$S/behi.pt" ] || $EVC train --init "$MODEL" --out "$S/behi.pt" \
    --samples "$S/train.npz" --samples "$S/train-fast.npz" --samples "$S/neg-train.npz" \
    --val "$S/val.npz" --val "$S/val-fast.npz" --val "$S/neg-val.npz" \
    --epochs "$EPOCHS" --lr 1e-4 --lr-schedule cosine --batch 32 --seed 0 --threads 2 \
    --thickness-augment 0.5 --no-progress | tee "$S/train.log"
  judge_on "$S/behi.pt" "$arm" "$OUT/eval-$arm.md"
done
