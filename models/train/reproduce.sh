#!/usr/bin/env bash
# One command: regenerate the training data, train DEFT, export the shipped model and its card.
#
#   models/train/reproduce.sh                      # the shipped model: 120k trajectories (both tasks), seed 1,
#                                                  # 11,000 steps on 1 CPU thread (about 95 min here)
#   COUNT=20000 STEPS=2000 models/train/reproduce.sh   # a quick run
#   DEVICE=cuda BATCH=1024 models/train/reproduce.sh
#   NAME=deft-panda-nocond models/train/reproduce.sh --no-conditioning   # the ablation model
#
# Variables (defaults): COUNT (120000) SEED (1) DATA (data/panda-COUNT-sSEED) OUT (runs/NAME) NAME (deft-panda)
# STEPS (11000) BATCH (256) DEVICE (cpu) THREADS (1: torch CPU threads; on a 2-core machine one thread is
# faster than two that contend with anything else) MAX_MINUTES (0 = no time limit) RESUME (empty; 1 = --resume)
# PY (.venv/bin/python) MODELS_DIR (models) TRAIN_XI (MODELS_DIR/deft-panda.train-xi.safetensors: the training
# ξ that deft eval's ID/OOD reads, written beside the card; the shipped models share one). Extra arguments go
# to `python -m deft_train.train`.
# Existing data (DATA/manifest.json) is reused, not regenerated.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
COUNT="${COUNT:-120000}"
SEED="${SEED:-1}"
NAME="${NAME:-deft-panda}"
DATA="${DATA:-$ROOT/data/panda-$COUNT-s$SEED}"
OUT="${OUT:-$ROOT/runs/$NAME}"
STEPS="${STEPS:-11000}"
THREADS="${THREADS:-1}"
BATCH="${BATCH:-256}"
DEVICE="${DEVICE:-cpu}"
MAX_MINUTES="${MAX_MINUTES:-0}"
PY="${PY:-$ROOT/.venv/bin/python}"
MODELS_DIR="${MODELS_DIR:-$ROOT/models}"

if [[ ! -x "$PY" ]]; then
  echo "reproduce.sh: no Python at $PY; create it with: make venv" >&2
  exit 2
fi

if [[ -f "$DATA/manifest.json" ]]; then
  echo "== data: reusing $DATA"
else
  echo "== data: generating $COUNT trajectories (both tasks, seed $SEED) into $DATA"
  t0=$(date +%s)
  (cd "$ROOT" && cargo run --release -- gen-data --count "$COUNT" --task both --seed "$SEED" --out "$DATA")
  echo "== data: $(( $(date +%s) - t0 )) s"
fi

extra=()
[[ "$MAX_MINUTES" != "0" ]] && extra+=(--max-minutes "$MAX_MINUTES")
[[ -n "${RESUME:-}" ]] && extra+=(--resume)

cd "$ROOT/models/train"
echo "== train: $STEPS steps, batch $BATCH, $DEVICE -> $OUT"
"$PY" -m deft_train.train --data "$DATA" --out "$OUT" --max-steps "$STEPS" --batch-size "$BATCH" \
  --device "$DEVICE" --threads "$THREADS" --seed "$SEED" "${extra[@]}" "$@"
echo "== export: $MODELS_DIR/$NAME.onnx + .json"
# The training ξ (ID/OOD of deft eval) beside the card; every model trained on this data shares one file.
# K = 5 denoising steps by default: as good as 25 after post-processing (README "Denoising steps").
"$PY" -m deft_train.export --checkpoint "$OUT/final.pt" --onnx "$MODELS_DIR/$NAME.onnx" --name "$NAME" \
  --default-steps 5 --train-data "$DATA" --train-xi "${TRAIN_XI:-$MODELS_DIR/deft-panda.train-xi.safetensors}"
