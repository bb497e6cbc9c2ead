#!/bin/bash
# The issue's own shape, live on LIGGGHTS: tiny preset, 4 temperatures x 3 photographed piles, sintering
# 0.04 /degC hidden in the truth; then, as a new user would: calibrate --measurements (X0), compare,
# diagnose, extend --add sintering, report. Usage: bench/live_4x3.sh [WORKDIR] (default /tmp/live_4x3);
# SNOWCAL=path/to/snowcal to use another install; JOBS=2 for two piles at a time. About 50 min on 2 cores.
set -u
S="${SNOWCAL:-snowcal}"
J="${JOBS:-1}"
W="${1:-/tmp/live_4x3}"
rm -rf "$W"; mkdir -p "$W"; cd "$W" || exit 2
t0=$(date +%s)
stamp() { echo "== $1  $(( $(date +%s) - t0 )) s"; }
$S init truth --preset tiny >/dev/null && $S init model --preset tiny >/dev/null
printf "experiment,temperature_c\nT-20,-20\nT-14,-14\nT-8,-8\nT-3,-3\n" > cond.csv
for step in synth calibrate compare diagnose extend report; do
  stamp "$step"
  case $step in
    synth) $S synth --study truth --effect "sintering:slope_per_C=0.04,T_ref_C=-10" --conditions cond.csv \
             --out m.csv --replicates 3 --observables angle_deg --seed 20261221 --jobs "$J" ;;
    calibrate) $S calibrate --study model --measurements m.csv --free X0 --jobs "$J" ;;
    compare) $S compare --study model --measurements m.csv --jobs "$J" ;;
    diagnose) $S diagnose --study model --measurements m.csv --jobs "$J" ;;
    extend) $S extend --study model --add sintering --measurements m.csv --jobs "$J" ;;
    report) $S report --study model ;;
  esac > "$step.txt" 2>&1
  echo "rc $?"; grep -v " [0-9]*/[0-9]* [0-9a-f]\{8\} " "$step.txt" | tail -30
done
stamp done
