#!/usr/bin/env bash
# A longer RED-Net run on a GPU, closer to the paper's: whole 768 x 384 tiles, D = 128 planes at twice the
# camera file's interval, from DEPTH_MIN (the paper's placement), RMSprop 1e-3 decaying by 0.9 every 5,000
# steps. Resumable: run it again and it continues from RUN/last.pt. Usage:
#   bash scripts/rednet_gpu.sh [RUN=rednet-gpu] [STEPS=150000]
set -euo pipefail
RUN=${1:-rednet-gpu}
STEPS=${2:-150000}
DATA=${DATA:-rednet-train-data}
# the training data: the recipe the bundled checkpoint was trained on (resumes if already there)
whugen run rednet-train.yaml -o "$DATA" --quiet
whugen rednet train "$DATA/mvs" -o "$RUN" --steps "$STEPS" --planes 128 --interval-scale 2 \
  --placement camfile --decay-steps 5000 --save-every 1000 --device cuda --export "$RUN/rednet_gpu.pt"
# the held-out check with the new weights
whugen run rednet-heldout.yaml -o rednet-heldout-data --quiet
whugen rednet eval rednet-heldout-data/mvs --split test --checkpoint "$RUN/rednet_gpu.pt" --device cuda \
  --report "$RUN/heldout.json"
