#!/usr/bin/env bash
# The Regressor numbers of benchmarks/RESULTS.md: the seed-0 simulated collection, cpu profile,
# efficientnet_lite0, raw images. Run alone (2 cores): each run takes 5-12 minutes here.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/sim0}
OUT=${OUT:-runs/regressor}
[ -f "$DATA/dataset.json" ] || .venv/bin/mfpose collect sim "$DATA" --objects mug,pitcher,remote --image-size 240x427 --seed 0
CROP="--orientation-crop 128 --crop-extent 0.2 --orientation-end stride8 --dropout 0"
run() { local name=$1; shift; /usr/bin/time -f "$name wall %e s" .venv/bin/mfpose regress train "$DATA" "$OUT/$name" "$@"; }
run mug_quatdif_faithful --object mug
run mug_quatdif_crop_no_stride8 --object mug --orientation-crop 128 --crop-extent 0.2
for obj in mug pitcher remote; do
  run ${obj}_quatdif --object $obj $CROP
  run ${obj}_mse --object $obj --loss mse+mse $CROP
done
run mug_quatdif_positions --object mug --split positions $CROP
