#!/usr/bin/env bash
# Issue 30's guards, A/B alternated in whole processes on one machine: BASE and NEW are two
# checkouts (put on PYTHONPATH in turn, the same venv). Per round and build: a first `tune
# --steps 30` and a first `reproduce` with an empty compile cache, then each warm; and a whole
# `ukjax sweep grid4d` (16384 rollouts x 20 s), whose steady rate meta.json reports.
# Usage: bash guards.sh BASE NEW ROUNDS > guards.tsv
set -uo pipefail
base=$1; new=$2; rounds=${3:-2}
echo -e "round\tbuild\tcommand\trun\tseconds\trc\trollout_steps_per_s"
t() {  # pythonpath, command words...
  local pp=$1; shift
  local t0 t1 rc
  t0=$(date +%s.%N)
  PYTHONPATH=$pp XDG_CACHE_HOME=$cache "$@" > /dev/null 2>&1; rc=$?
  t1=$(date +%s.%N)
  echo -e "$(echo "$t1 - $t0" | bc)\t$rc"
}
for r in $(seq "$rounds"); do
  for build in base new; do
    if [ "$build" = base ]; then pp=$base; else pp=$new; fi
    for cmd in tune reproduce sweep; do
      cache=$(mktemp -d); out=$(mktemp -d)
      runs="first warm"; [ "$cmd" = sweep ] && runs="warm"
      [ "$cmd" = sweep ] && PYTHONPATH=$pp XDG_CACHE_HOME=$cache ukjax sweep "$pp/sweeps/grid4d.toml" --out "$out/w" --no-progress > /dev/null 2>&1
      for run in $runs; do
        rm -rf "$out/r"
        case $cmd in
          tune) res=$(t "$pp" ukjax tune --steps 30 --out "$out/r" --no-progress); rate="" ;;
          reproduce) res=$(t "$pp" ukjax reproduce --out "$out/r" --no-progress); rate="" ;;
          sweep) res=$(t "$pp" ukjax sweep "$pp/sweeps/grid4d.toml" --out "$out/r" --no-progress)
                 rate=$(python3 -c "import json; print(json.load(open('$out/r/meta.json'))['rollout_steps_per_s'])" 2>/dev/null) ;;
        esac
        echo -e "$r\t$build\t$cmd\t$run\t$res\t$rate"
      done
      rm -rf "$cache" "$out"
    done
  done
done
