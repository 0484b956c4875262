#!/usr/bin/env bash
# Two control-point branches on the same budget, side by side on the two cores.
#
#     bash scripts/compare_point_heads.sh STEPS_FC STEPS_HEATMAP [RUNS_DIR]
#
# Both start from the weights of the detector trained on the paper's five objects alone
# (detector_tless5.pt: backbone, RPN, box head, and the fc arm those of its control-point
# perceptron that fit; the heatmap arm starts its branch fresh) and train on
# data/train (today's corner labels) with one torch thread each, at the same time, so each
# gets one core. Choose the step counts so both take the same time (one CPU-hour each in
# docs/detector_directions.md). Then each is judged on the breakdown of --eval-only.
# Stopped runs continue when the script is run again (--resume).
set -euo pipefail
steps_fc=${1:?steps of the fc arm}
steps_heatmap=${2:?steps of the heatmap arm}
runs=${3:-runs/compare}
cornet=${CORNET:-.venv/bin/cornet}
mkdir -p "$runs"

arm() {  # NAME STEPS extra options...
    local name=$1 steps=$2
    shift 2
    local resume=()
    [[ -f "$runs/$name/last.pt" ]] && resume=(--resume)
    "$cornet" train --data data/train --out "$runs/$name" --init src/cornet/assets/detector_tless5.pt \
        --steps "$steps" --crop 384 --threads 1 --workers 0 --warmup-steps 100 --checkpoint-every 100 \
        --val-every 100000 "${resume[@]}" "$@" > "$runs/$name.log" 2>&1
}

arm fc "$steps_fc" --point-head fc &
arm heatmap "$steps_heatmap" --point-head heatmap --point-rois 32 &
wait

for name in fc heatmap; do
    "$cornet" train --eval-only --checkpoint "$runs/$name/detector.pt" \
        --val data/val_new --val-images 150 | tee "$runs/$name.eval.md"
done
