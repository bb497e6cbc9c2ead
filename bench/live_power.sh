#!/bin/bash
# Fresh live repeats of the shape (real LIGGGHTS, tiny preset): 4 temperatures x 3 photographed
# piles, sintering SLOPE /degC hidden in the truth (T_ref -10 degC), each repeat fresh truth piles and
# photographs (synth --pile-seed SEED --seed SEED); then
# calibrate --measurements --free X0, diagnose, extend --add sintering, as a new user would.
# Usage: bench/live_power.sh WORKDIR WORLD SEED [SEED ...]
#   WORLD: "default" (the tiny apparatus) or "wide" (platform 8 mm, drop 6 mm: a different apparatus);
#   env SNOWCAL (default snowcal), JOBS (default 1), SLOPE (default 0.04; 0: a negative control),
#   STEPS (default "synth calibrate diagnose extend"; "diagnose_drop" re-runs diagnose on a copy of the
#   model with --doubtful drop, the photos the image method doubts left out, on the cached piles;
#   "t_calibrate t_diagnose t_extend" do the same three on m_t.csv, the same photos with the photo's
#   traditional angle read as a second observable (a blank angle_traditional_deg column), in a fresh
#   model study model_t that starts with model's piles in its cache).
# Tabulate with: python bench/live_power.py WORKDIR (writes bench/live_power.md).
set -u
S="${SNOWCAL:-snowcal}"
J="${JOBS:-1}"
SL="${SLOPE:-0.04}"
W="$1"; WORLD="$2"; shift 2
mkdir -p "$W"
for SEED in "$@"; do
  D="$W/$WORLD-$SEED"
  t0=$(date +%s)
  if [[ " ${STEPS:-synth} " == *" synth "* ]]; then
    rm -rf "$D"; mkdir -p "$D"; cd "$D" || exit 2
    $S init truth --preset tiny >/dev/null && $S init model --preset tiny >/dev/null
  else
    cd "$D" || exit 2  # later steps on a repeat made before
  fi
  case $WORLD in
    default) printf "experiment,temperature_c\nT-20,-20\nT-14,-14\nT-8,-8\nT-3,-3\n" > cond.csv ;;
    wide) printf "experiment,temperature_c,platform_diameter_mm,drop_height_mm\n" > cond.csv
          for T in -20 -14 -8 -3; do echo "T$T,$T,8,6" >> cond.csv; done ;;
    *) echo "unknown world $WORLD"; exit 2 ;;
  esac
  for step in ${STEPS:-synth calibrate diagnose extend}; do
    s0=$(date +%s)
    case $step in
      synth) $S synth --study truth --effect "sintering:slope_per_C=$SL,T_ref_C=-10" --conditions cond.csv \
               --out m.csv --replicates 3 --observables angle_deg --seed "$SEED" --pile-seed "$SEED" \
               --jobs "$J" ;;
      calibrate) $S calibrate --study model --measurements m.csv --free X0 --jobs "$J" ;;
      diagnose) $S diagnose --study model --measurements m.csv --jobs "$J" ;;
      extend) $S extend --study model --add sintering --measurements m.csv --jobs "$J" ;;
      t_calibrate) sed 's/\r$//; 1s/$/,angle_traditional_deg/; 2,$s/$/,/' m.csv > m_t.csv &&
               rm -rf model_t && $S init model_t --preset tiny >/dev/null && mkdir -p model_t/runs &&
               { [ ! -d model/runs ] || cp -a model/runs/. model_t/runs/; } &&
               $S calibrate --study model_t --measurements m_t.csv --free X0 --jobs "$J" ;;
      t_diagnose) $S diagnose --study model_t --measurements m_t.csv --jobs "$J" ;;
      t_extend) $S extend --study model_t --add sintering --measurements m_t.csv --jobs "$J" ;;
      diagnose_drop) rm -rf model_drop && cp -a model model_drop && rm -rf model_drop/extended-sintering &&
               $S diagnose --study model_drop --measurements m.csv --doubtful drop --jobs "$J" ;;
    esac > "$step.txt" 2>&1
    echo "$step rc $? $(( $(date +%s) - s0 )) s" >> steps.txt
  done
  echo "slope $SL world $WORLD seed $SEED total $(( $(date +%s) - t0 )) s" >> steps.txt
  cd - >/dev/null
done
