#!/usr/bin/env bash
# Service vs engine throughput with a real model (docs/measurements/): the engine alone
# (`deft bench-engine`), then `deft serve` loaded by `deft loadgen` at several concurrencies, 8 samples
# per Plan. Needs the release build (cargo build --release) and the venv's ONNX Runtime (make venv).
#
#   scripts/measure-service.sh [OUT_DIR] [MODEL_CARD]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-docs/measurements/trained-model}"
MODEL="${2:-models/deft-panda.json}"
ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(ls .venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1* | tail -1)}"
export ORT_DYLIB_PATH
B=target/release/deft
ADDR=127.0.0.1:50061
mkdir -p "$OUT"
echo "== engine alone"
$B bench-engine --model "$MODEL" --max-batch 64 --intra-threads 1 --requests 256 --batches 1,8,32,64 > "$OUT/bench-engine.json"
echo "== deft serve"
$B serve --model "$MODEL" --listen $ADDR --metrics-listen 127.0.0.1:9191 --intra-threads 1 --max-batch 64 \
  --queue-capacity 512 --max-plans-in-flight 64 > /tmp/deft-measure-serve.log 2>&1 &
SP=$!
trap 'kill -TERM $SP 2>/dev/null || true' EXIT
for _ in $(seq 120); do $B healthcheck --addr $ADDR >/dev/null 2>&1 && break; sleep 1; done
$B healthcheck --addr $ADDR
for run in "1 24 unconstrained" "8 120 unconstrained" "64 256 unconstrained" "8 64 constrained"; do
  set -- $run
  echo "== loadgen: Plan, c = $1, $2 calls, $3"
  $B loadgen --addr $ADDR --call plan -c "$1" -n "$2" --samples 8 --task "$3" -o "$OUT/plan-$3-c$1.json"
done
echo "== loadgen: Validate, c = 8"
$B loadgen --addr $ADDR --call validate -c 8 -n 2000 -o "$OUT/validate-c8.json"
grep VmHWM /proc/$SP/status | tee "$OUT/serve-vmhwm.txt"
kill -TERM $SP
wait $SP || true
trap - EXIT
echo "== done: $OUT"
