#!/usr/bin/env bash
# Issue 31's guard: the omni robot through the system interface gives main's numbers.
# Runs the same commands with BASE (a checkout of main at the commit before the issue's first
# change, on PYTHONPATH) and with this tree, then compares every number (compare.py).
# The shipped sweeps run shortened (T = 1 s, t_s = 0.5 s; grid4d's k_a axis cut to 2 values) to
# fit the session. Usage: bash equivalence.sh BASE_CHECKOUT OUT_DIR
set -euo pipefail
base=$1; out=$2
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
mkdir -p "$out/specs"
python "$here/short_specs.py" "$root/sweeps" "$out/specs"
for build in base new; do
  if [ "$build" = base ]; then pp=$base; else pp=$root; fi
  d="$out/$build"; rm -rf "$d"; mkdir -p "$d"
  export PYTHONPATH=$pp
  ukjax reproduce --T 4 --no-sweep --no-progress --out "$d/reproduce" > /dev/null
  for s in "$out"/specs/*.toml; do
    ukjax sweep "$s" --out "$d/sweep_$(basename "$s" .toml)" --no-progress > /dev/null
  done
  ukjax tune --T 2 --set t_s=1 --steps 5 --method gradient --no-progress --out "$d/tune_arc" > /dev/null
  ukjax tune --T 2 --set t_s=1 --steps 3 --method cmaes --no-progress --out "$d/tune_cmaes" > /dev/null
  ukjax tune --T 2 --set t_s=1 --steps 5 --controller pid --robust 4 --no-progress --out "$d/tune_pid" > /dev/null
  ukjax simulate --gains circle_arc_24V_tc5ms --T 2 --set t_s=1 --out "$d/sim_hw" > /dev/null
done
unset PYTHONPATH
python "$here/compare.py" "$out/base" "$out/new"
