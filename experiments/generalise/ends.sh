#!/bin/bash
# The full stack at each of the 20 sensor range ends (docs/results.md, "Generalisation"), 20 shots
# each: MODEL=models/behi.onnx OUT=ends.txt [MODES="hardware deadline"] bash experiments/generalise/ends.sh
E=.venv/bin/evcatcher
MODEL=${MODEL:-models/behi.onnx}; OUT=${OUT:-ends.txt}
: > $OUT
for pv in threshold_on=0.06 threshold_on=0.5 threshold_off=0.06 threshold_off=0.5 refractory_us=10 refractory_us=1000 cutoff_hz=50 cutoff_hz=10000 background_activity_hz=0.001 background_activity_hz=1.0 latency_jitter_us=1 latency_jitter_us=300 readout_period_us=1 readout_period_us=1000 ball_radius_scale=0.9 ball_radius_scale=1.25 illumination=0.25 illumination=4 wall_mean=0.1 wall_mean=0.6; do
  for m in ${MODES:-hardware}; do
    extra=""; [ $m = deadline ] && extra='--set estimate.motion_model="drag"'
    out=$($E demo --shots 20 --seed 1 --mode $m $extra --set infer.model_path="\"$MODEL\"" --set sensor_ranges.enabled=true --set 'sensor_ranges.others="nominal"' --set sensor_ranges.$pv 2>&1 | grep -E "^caught|estimate error")
    echo "$pv $m: $(echo $out | tr '\n' ' ')" | tee -a $OUT
  done
done
