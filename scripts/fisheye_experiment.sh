#!/usr/bin/env bash
# Issue 17 part 5: what does the periphery add? Train the `medium` preset on pinhole and on
# fisheye renders of the same six subjects (same seeds: the same stomach, texture and path,
# tests/test_field_angle.py), test both on fisheye subjects 1-2 (and on pinhole subjects 1-2
# for reference); each ablation.md holds Tables I/II and "Depth by field angle" (inside and
# outside the pinhole's 50-degree half field of view, docs/optics.md); OUT/summary.md puts the
# two field-angle tables together. Rerunning the same command continues where it stopped.
#
#   scripts/fisheye_experiment.sh OUT            # env: METHODS (direct,generalized), SEEDS (1)
#
# PINHOLE_FROM=DIR reuses a finished `endosim ablate --preset medium` (the default split, e.g. the
# medium ablation itself): its data/subject_1..6 are the pinhole subjects and its trained runs
# of METHODS are copied in, so only the fisheye arm trains (about half the time). Its subjects
# are the same stomachs, textures and paths (the same dataset command), rendered by whichever
# version made DIR.
#
# Estimate on the 2-core machine (measured: render 5.6 frames/s pinhole, 4.0 fisheye at 160 x 128;
# a medium training step ~1.5 s direct / 1.8 s generalized on pinhole, ~2.8 / 3.3 s on fisheye;
# eval ~0.1 s a frame, 4800 frames per run): renders ~26 min, training ~63 min per seed for
# direct,generalized (both cameras), evaluation ~30 min per seed: about 2 hours at SEEDS=1,
# 3.5 hours at SEEDS=2; METHODS=direct SEEDS=2 about 2 hours.
set -euo pipefail
OUT=${1:?usage: scripts/fisheye_experiment.sh OUT}
METHODS=${METHODS:-direct,generalized}
SEEDS=${SEEDS:-1}
ENDOSIM=${ENDOSIM:-endosim}
# the medium preset's dataset (train/ablate.py DATASETS["medium"]): 600 frames at 160 x 128, seed 0
N=600
SIZE=160x128
PINHOLE_FROM=${PINHOLE_FROM:-}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
if [ -n "$PINHOLE_FROM" ]; then
  PINHOLE_FROM=$(cd "$PINHOLE_FROM" && pwd)
  declare -A DATA=([pinhole]="$PINHOLE_FROM/data" [fisheye]="$OUT/data/fisheye")
  # the training data's paths must stay those the runs were trained on (ablate checks them)
  for row in ${METHODS//,/ }; do
    for ((k = 0; k < SEEDS; k++)); do
      src="$PINHOLE_FROM/runs/${row//[^A-Za-z0-9._-]/_}/seed_$k"
      dst="$OUT/trained_on_pinhole/runs/${row//[^A-Za-z0-9._-]/_}/seed_$k"
      if [ -f "$src/last.pt" ] && [ ! -e "$dst" ]; then mkdir -p "$(dirname "$dst")"; cp -r "$src" "$dst"; fi
    done
  done
else
  declare -A DATA=([pinhole]="$OUT/data/pinhole" [fisheye]="$OUT/data/fisheye")
  $ENDOSIM dataset --subjects 6 --n $N --size $SIZE --seed 0 --out "${DATA[pinhole]}" --quiet
fi
$ENDOSIM dataset --scene stomach_fisheye --subjects 6 --n $N --size $SIZE --seed 0 --out "${DATA[fisheye]}" --quiet
# each test set pools subjects 1 and 2 (a dataset folder of links)
for cam in pinhole fisheye; do
  mkdir -p "$OUT/sets/${cam}_test"
  for k in 1 2; do ln -sfn "${DATA[$cam]}/subject_$k" "$OUT/sets/${cam}_test/subject_$k"; done
done
for cam in pinhole fisheye; do
  d=${DATA[$cam]}
  $ENDOSIM ablate --out "$OUT/trained_on_$cam" --preset medium --seeds "$SEEDS" --methods "$METHODS" --quiet \
    --train "$d/subject_3" "$d/subject_4" "$d/subject_5" "$d/subject_6" \
    --test "$OUT/sets/fisheye_test" "$OUT/sets/pinhole_test"
done
{
  echo "# Pinhole vs fisheye training (issue 17 part 5): depth by field angle on the fisheye test subjects"
  for cam in pinhole fisheye; do
    echo; echo "## Trained on $cam subjects 3-6 ($OUT/trained_on_$cam/ablation.md)"; echo
    awk '/^## Depth by field angle/{on=1; next} on && /^## /{on=0} on' "$OUT/trained_on_$cam/ablation.md"
  done
} > "$OUT/summary.md"
echo "wrote $OUT/summary.md"
