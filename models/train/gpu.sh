#!/usr/bin/env bash
# The recipe of the shipped model, larger, for one GPU session of about 15 minutes (the device tool's
# budget): fresh data on all cores, the (64, 128, 256) UNet from scratch with the geometry terms and
# conditioning dropout, batch 1024 for MINUTES, then the export beside the shipped model as NAME
# (default deft-panda-gpu; compare it with `deft eval --quick --planners deft --model models/NAME.json`
# before it replaces anything). Everything it needs is in the working tree and the venv; nothing is
# downloaded.
#
#   models/train/gpu.sh                                   # on the GPU machine, from the repository root
#   DEVICE=cpu COUNT=400 MINUTES=0.2 BATCH=32 models/train/gpu.sh  # a dry run of the same steps on a CPU
#
# Variables (defaults): DEVICE (cuda) COUNT (120000) SEED (1) DATA (data/panda-COUNT-sSEED) NAME
# (deft-panda-gpu) OUT (runs/NAME) MINUTES (9: training wall time; data ~2 min and export ~1 min come on
# top) STEPS (40000: the cosine schedule's length; MINUTES stops it first) BATCH (1024) DOWN ("64 128 256")
# LR (1e-3) CONSTRAINT (2e-5) FLOOR (2e-4) DROPOUT (0.1) THREADS (0: all cores for torch) PY MODELS_DIR.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
DEVICE="${DEVICE:-cuda}"
COUNT="${COUNT:-120000}"
SEED="${SEED:-1}"
DATA="${DATA:-$ROOT/data/panda-$COUNT-s$SEED}"
NAME="${NAME:-deft-panda-gpu}"
OUT="${OUT:-$ROOT/runs/$NAME}"
MINUTES="${MINUTES:-9}"
STEPS="${STEPS:-40000}"
BATCH="${BATCH:-1024}"
DOWN="${DOWN:-64 128 256}"
LR="${LR:-1e-3}"
CONSTRAINT="${CONSTRAINT:-2e-5}"
FLOOR="${FLOOR:-2e-4}"
DROPOUT="${DROPOUT:-0.1}"
THREADS="${THREADS:-0}"
PY="${PY:-$ROOT/.venv/bin/python}"
MODELS_DIR="${MODELS_DIR:-$ROOT/models}"
DEFT="${DEFT:-$ROOT/target/release/deft}"

[[ -x "$PY" ]] || { echo "gpu.sh: no Python at $PY (make venv)" >&2; exit 2; }
[[ -x "$DEFT" ]] || { echo "gpu.sh: no $DEFT (cargo build --release)" >&2; exit 2; }
if [[ "$DEVICE" == cuda ]]; then
  "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" \
    || { echo "gpu.sh: torch sees no CUDA device (DEVICE=cpu for a dry run)" >&2; exit 2; }
fi
[[ "$THREADS" == 0 ]] && THREADS="$(nproc)"
t0=$(date +%s)
if [[ ! -f "$DATA/manifest.json" ]]; then
  echo "== data: $COUNT trajectories on $(nproc) cores -> $DATA"
  "$DEFT" gen-data --count "$COUNT" --task both --seed "$SEED" --out "$DATA"
fi
echo "== data ready after $(( $(date +%s) - t0 )) s; train $MINUTES min on $DEVICE -> $OUT"
cd "$ROOT/models/train"
# shellcheck disable=SC2086 # DOWN is three numbers
"$PY" -m deft_train.train --data "$DATA" --out "$OUT" --device "$DEVICE" --threads "$THREADS" \
  --seed "$SEED" --batch-size "$BATCH" --max-steps "$STEPS" --max-minutes "$MINUTES" --down-dims $DOWN \
  --lr "$LR" --warmup-steps 500 --constraint-weight "$CONSTRAINT" --floor-weight "$FLOOR" \
  --cond-dropout "$DROPOUT" --val-every 1000 --ckpt-every 1000 --no-progress
echo "== export $MODELS_DIR/$NAME.onnx after $(( $(date +%s) - t0 )) s"
"$PY" -m deft_train.export --checkpoint "$OUT/final.pt" --onnx "$MODELS_DIR/$NAME.onnx" --name "$NAME" \
  --default-steps 5 --train-data "$DATA" --train-xi "$MODELS_DIR/$NAME.train-xi.safetensors"
echo "== done after $(( $(date +%s) - t0 )) s"
