#!/usr/bin/env bash
# The point refiner trained with and without procedurally generated parts, the same budget.
#
#     bash scripts/compare_random_parts.sh [STEPS] [RUNS_DIR]
#
# Makes (or completes) three datasets: the paper's training objects alone (T-LESS 6, 19, 25,
# 27, 28), the same with half the labelled instances random parts (cornet.synth.random_parts,
# 40 of them; never the test objects), and 30 images of the unseen objects (7, 8, 20, 26, 29)
# to validate on. Then trains one refiner on each training set, one after the other on both
# cores, the same steps, seed and schedule; each validates on the unseen objects every 500
# steps (RUN/val_log.csv). Stopped runs continue when the script is run again.
set -euo pipefail
steps=${1:-2000}
runs=${2:-runs/random_parts}
images=${IMAGES:-2000}
cornet=${CORNET:-.venv/bin/cornet}
mkdir -p "$runs"

"$cornet" synth --out data/val_new --objects 7,8,20,26,29 --images 30 --seed 101
"$cornet" synth --out data/train_tless --images "$images" --seed 1
"$cornet" synth --out data/train_mixed --images "$images" --seed 1 --random-parts 40

for name in tless mixed; do
    resume=()
    [[ -f "$runs/$name/last.pt" ]] && resume=(--resume)
    "$cornet" train-refiner --data "data/train_$name" --out "$runs/$name" --val data/val_new \
        --steps "$steps" --val-every 500 --val-images 30 --checkpoint-every 250 "${resume[@]}" \
        > "$runs/$name.log" 2>&1
    tail -n 3 "$runs/$name/val_log.csv"
done
