#!/usr/bin/env bash
# A/B of whole `ukjax reproduce` processes: BASE (a checkout of main before issue 30, on
# PYTHONPATH) against this tree, alternated, each first run with an empty compile cache and then
# warm. Usage: bash ab_reproduce.sh BASE_CHECKOUT ROUNDS > out.tsv
set -euo pipefail
base=$1; rounds=${2:-2}
echo -e "round\tbuild\trun\tseconds"
for r in $(seq "$rounds"); do
  for build in base new; do
    cache=$(mktemp -d); out=$(mktemp -d)
    for run in first warm; do
      rm -rf "$out/r"
      if [ "$build" = base ]; then pp=$base; else pp=; fi
      t0=$(date +%s.%N)
      PYTHONPATH=$pp XDG_CACHE_HOME=$cache ukjax reproduce --out "$out/r" --no-progress > /dev/null 2>&1
      t1=$(date +%s.%N)
      echo -e "$r\t$build\t$run\t$(echo "$t1 - $t0" | bc)"
    done
    rm -rf "$cache" "$out"
  done
done
