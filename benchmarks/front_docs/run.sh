#!/bin/sh
# The fronts of docs/front.md ("What each controller costs"): circle, 24 V, Tc 1 ms and 5 ms,
# delay 1, measurement noise (noise_q 1e-4 m, noise_v 1e-3 m/s), ARC and PID (PID with the
# freeze anti-windup, as the shipped gains), objectives e_ss_rms and U_rms, the defaults of
# `ukjax front` otherwise (8 runs x 16 candidates x 32 generations = 4096 rollouts), seed 0;
# tune's shipped single-objective results marked (--tuned). Usage: sh run.sh OUT_ROOT [T]
set -e
OUT=${1:?usage: sh run.sh OUT_ROOT [T]}
T=${2:-20}
NOISE="--set U_max=24 --set noise_q=1e-4 --set noise_v=1e-3 --delay 1"
for tc in 1 5; do
  ukjax front --controller arc $NOISE --control-period 0.00$tc --T "$T" --objectives e_ss_rms,U_rms \
      --tuned circle_arc_24V_tc${tc}ms --seed 0 --no-progress --out "$OUT/arc_tc${tc}ms"
  ukjax front --controller pid $NOISE --control-period 0.00$tc --anti-windup freeze --T "$T" \
      --objectives e_ss_rms,U_rms --tuned circle_pid_24V_tc${tc}ms --seed 0 --no-progress --out "$OUT/pid_tc${tc}ms"
  ukjax compare "$OUT/arc_tc${tc}ms" "$OUT/pid_tc${tc}ms" --labels "ARC,PID" --out "$OUT/compare_tc${tc}ms"
done
