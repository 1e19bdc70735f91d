#!/usr/bin/env bash
# A/B of sweep throughput against the C kernel (issue 31's guard): BASE (main before the system
# interface, on PYTHONPATH) and this tree, alternated ROUNDS times, each a fresh process of
# ab_sweep.py (one JSON line: ukjax and C rollout-steps/s and their ratio, the same process).
# Usage: bash ab_sweep.sh BASE_CHECKOUT ROUNDS > ab_sweep.jsonl
set -euo pipefail
base=$1; rounds=${2:-3}
here=$(cd "$(dirname "$0")" && pwd)
for r in $(seq "$rounds"); do
  for build in base new; do
    if [ "$build" = base ]; then pp=$base; else pp=$(cd "$here/../.." && pwd); fi
    line=$(PYTHONPATH=$pp python "$here/ab_sweep.py")
    echo "{\"round\": $r, \"build\": \"$build\", ${line#\{}"
  done
done
