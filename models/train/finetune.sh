#!/usr/bin/env bash
# Stage 2 of the shipped model: fine-tune an exported model with the geometry terms and conditioning
# dropout (models/train/README.md, "The shipped model"), then export it in its place.
#
#   models/train/finetune.sh                       # the shipped model: from the 11,000-step stage-1 model
#                                                  # (INIT), 8,000 steps on 1 CPU thread (about 80 min here)
#   INIT=models/deft-panda.onnx STEPS=2000 models/train/finetune.sh   # continue the shipped model further
#   DEVICE=cuda BATCH=1024 models/train/finetune.sh
#
# Variables (defaults): INIT (runs/deft-panda/final.pt's export, else models/deft-panda.onnx: the ONNX file
# to start from, its card beside it) COUNT SEED DATA (as reproduce.sh; the same data) OUT (runs/NAME-ft)
# NAME (deft-panda) STEPS (8000) LR (1e-4) WARMUP (300) CONSTRAINT (2e-5) FLOOR (2e-4) DROPOUT (0.1)
# BATCH (256) DEVICE (cpu) THREADS (1) MAX_MINUTES (0) RESUME (empty; 1 = --resume) PY MODELS_DIR TRAIN_XI.
# Extra arguments go to `python -m deft_train.train`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
COUNT="${COUNT:-120000}"
SEED="${SEED:-1}"
NAME="${NAME:-deft-panda}"
DATA="${DATA:-$ROOT/data/panda-$COUNT-s$SEED}"
OUT="${OUT:-$ROOT/runs/$NAME-ft}"
INIT="${INIT:-$ROOT/models/$NAME.onnx}"
STEPS="${STEPS:-8000}"
LR="${LR:-1e-4}"
WARMUP="${WARMUP:-300}"
CONSTRAINT="${CONSTRAINT:-2e-5}"
FLOOR="${FLOOR:-2e-4}"
DROPOUT="${DROPOUT:-0.1}"
THREADS="${THREADS:-1}"
BATCH="${BATCH:-256}"
DEVICE="${DEVICE:-cpu}"
MAX_MINUTES="${MAX_MINUTES:-0}"
PY="${PY:-$ROOT/.venv/bin/python}"
MODELS_DIR="${MODELS_DIR:-$ROOT/models}"

if [[ ! -x "$PY" ]]; then
  echo "finetune.sh: no Python at $PY; create it with: make venv" >&2
  exit 2
fi
if [[ ! -f "$INIT" || ! -f "${INIT%.onnx}.json" ]]; then
  echo "finetune.sh: INIT=$INIT: no ONNX file with its card beside it" >&2
  exit 2
fi
if [[ ! -f "$DATA/manifest.json" ]]; then
  echo "== data: generating $COUNT trajectories (both tasks, seed $SEED) into $DATA"
  (cd "$ROOT" && cargo run --release -- gen-data --count "$COUNT" --task both --seed "$SEED" --out "$DATA")
fi

extra=()
[[ "$MAX_MINUTES" != "0" ]] && extra+=(--max-minutes "$MAX_MINUTES")
[[ -n "${RESUME:-}" ]] && extra+=(--resume)
# The start is copied first: exporting over INIT (the default) must not change what a resumed run reads.
START="$OUT/start-$(basename "$INIT")"
mkdir -p "$OUT"
if [[ -z "${RESUME:-}" ]]; then
  cp "$INIT" "$START"
  cp "${INIT%.onnx}.json" "${START%.onnx}.json"
fi

cd "$ROOT/models/train"
echo "== fine-tune: $STEPS steps from $INIT, batch $BATCH, $DEVICE -> $OUT"
"$PY" -m deft_train.train --data "$DATA" --out "$OUT" --max-steps "$STEPS" --batch-size "$BATCH" \
  --device "$DEVICE" --threads "$THREADS" --seed "$SEED" --init-onnx "$START" --lr "$LR" \
  --warmup-steps "$WARMUP" --constraint-weight "$CONSTRAINT" --floor-weight "$FLOOR" \
  --cond-dropout "$DROPOUT" --ckpt-every 500 --val-every 500 "${extra[@]}" "$@"
echo "== export: $MODELS_DIR/$NAME.onnx + .json (and the guidance-0 ablation $NAME-guidance0)"
"$PY" -m deft_train.export --checkpoint "$OUT/final.pt" --onnx "$MODELS_DIR/$NAME.onnx" --name "$NAME" \
  --default-steps 5 --train-data "$DATA" --train-xi "${TRAIN_XI:-$MODELS_DIR/deft-panda.train-xi.safetensors}"
"$PY" -m deft_train.export --checkpoint "$OUT/final.pt" --onnx "$MODELS_DIR/$NAME-guidance0.onnx" \
  --name "$NAME-guidance0" --default-steps 5 --guidance-scale 0 --train-data "$DATA" \
  --train-xi "${TRAIN_XI:-$MODELS_DIR/deft-panda.train-xi.safetensors}"
