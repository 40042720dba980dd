#!/usr/bin/env bash
# Run the examples against a real server: start target/release/deft serve with the shipped model on
# free local ports, wait for health SERVING, run examples/plan_client (Rust), examples/plan_client.py
# and examples/sequence_in_scene.py (Python, the installed deft_client), stop the server. Exit status:
# 0 when every example exited 0, else 1 (each failure named).
#
#   cargo build --release --bin deft --examples && scripts/run_examples.sh
#
# PYTHON picks the interpreter that has deft_client (default .venv/bin/python, else python3).
set -u
cd "$(dirname "$0")/.."
DEFT=target/release/deft
CLIENT=target/release/examples/plan_client
PYTHON=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
for f in "$DEFT" "$CLIENT"; do
    [ -x "$f" ] || { echo "run_examples: $f not built (cargo build --release --bin deft --examples)" >&2; exit 1; }
done
PORT=$("$PYTHON" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
ADDR=127.0.0.1:$PORT
LOG=$(mktemp)
"$DEFT" serve --listen "$ADDR" --metrics-listen off --model models/deft-panda.json >"$LOG" 2>&1 &
SERVER=$!
trap 'kill "$SERVER" 2>/dev/null; wait "$SERVER" 2>/dev/null; rm -f "$LOG"' EXIT
for _ in $(seq 1 300); do
    "$DEFT" healthcheck --addr "$ADDR" --timeout 1s >/dev/null 2>&1 && break
    kill -0 "$SERVER" 2>/dev/null || { echo "run_examples: the server exited:" >&2; cat "$LOG" >&2; exit 1; }
    sleep 0.1
done
"$DEFT" healthcheck --addr "$ADDR" --timeout 1s >/dev/null 2>&1 || { echo "run_examples: no SERVING on $ADDR" >&2; cat "$LOG" >&2; exit 1; }
failed=0
run() {
    echo "== $*"
    "$@" || { echo "run_examples: FAILED (exit $?): $*" >&2; failed=1; }
}
run "$CLIENT" "http://$ADDR"
run "$PYTHON" examples/plan_client.py --addr "$ADDR"
run "$PYTHON" examples/sequence_in_scene.py --addr "$ADDR"
exit $failed
